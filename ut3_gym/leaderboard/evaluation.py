"""Episodes: every (entry, setting, task, test stream, seed) job, and the live-trace cache.

Episodes run from the shipped tables (microseconds per step) and live where no table exists
(warm init); live traces are cached with a manifest (the trace's SHA-256), as tables are, so a
rerun recomputes only what a changed entry, checkpoint or task invalidates. A trace whose
manifest is missing, unreadable or does not match is named in a warning and rebuilt. The
streaming oracle's decisions (an exact dynamic program per stream and speed) are cached the
same way, as one-column traces (``action``), and replayed through the env.

In one process the episodes of an :func:`evaluate` share their envs and built-in policies
(:class:`_Shared`), and a table episode is kept by column (:func:`~ut3_gym.agents.rollout.play`)
until its DataFrame is read (:class:`Traces`): built per episode, they cost more than the
episode's 100 table steps.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import pandas as pd
from tqdm import tqdm

from ut3_gym._internal.arguments import checked
from ut3_gym._internal.paths import SHIPPED_TRACES
from ut3_gym._internal.runner import ENGINES, run_jobs
from ut3_gym.agents.registry import policy_class
from ut3_gym.agents.rollout import Columns, play, rollout, trace_frame
from ut3_gym.envs.common import ActionError
from ut3_gym.envs.protocols import PROTOCOLS
from ut3_gym.leaderboard.checks import env_settings, plugin_error
from ut3_gym.leaderboard.entries import Entry, check_references, entry_policy, importable_from
from ut3_gym.leaderboard.statistics import normalized_scores
from ut3_gym.leaderboard.trace_cache import (
    _cached,
    _streaming_oracle,
    _trace_key,
    write_cached_trace,
)
from ut3_gym.tasks import get_task, tasks

"""The trace cache shipped with a repository checkout (absent in an installed wheel): read,
never written, by boards that write elsewhere."""

TraceKey = tuple[str, int, str, int, int]
"""(entry, setting, task, stream seed, policy seed) of one episode."""


@dataclass(frozen=True)
class Job:
    """One episode to run."""

    entry: str
    policy: str
    setting: int
    params: dict[str, Any] = field(hash=False)
    task: str = ""
    stream_seed: int = 0
    seed: int = 0
    folder: str = ""
    """The entry file's folder: a ``module:Class`` policy is imported from there."""
    protocol: str = "lambda"
    """``lambda`` (``UT3Stream``) or ``streaming`` (``UT3StreamRT``, from tables only)."""
    speed: float = 1.0
    """The streaming device's speed-up over the profile (streaming only)."""
    length: int | None = None
    """[frames] Stream length (None: the test split's, 100)."""


def streamable(policy: Any) -> bool:
    """Whether a policy can play the streaming board (tables only: not warm init)."""
    return (getattr(policy, "env_kwargs", {}) or {}).get("ttt_init", "scratch") != "warm"


def _env_for(
    policy: Any, task: str, protocol: str = "lambda", speed: float = 1.0, length: int | None = None
) -> gym.Env:
    p = PROTOCOLS.lookup(protocol)
    kwargs = {**p.board_kwargs, **(getattr(policy, "env_kwargs", {}) or {})}
    if length is not None:
        kwargs["length"] = length
    if p.speeds:
        kwargs["speed"] = speed
    return gym.make(p.env_id(task), split="test", **kwargs)


class _Shared:
    """What the episodes of one :func:`evaluate` share in a process (building them per
    episode cost more than the episode): one env per configuration and one policy per
    built-in setting.

    An env is handed back only after an episode that replayed a table: ``reset`` rebuilds
    all of an episode's state there (a live env, which holds a network, is closed). A
    built-in policy's ``reset`` rebuilds all of its per-episode state
    (:mod:`ut3_gym.agents.baselines`;
    an SB3 entry's model is loaded once, not once per stream); a ``module:Class`` policy is
    the user's code and is built for every episode, as before.
    """

    def __init__(self) -> None:
        self.envs: dict[tuple, gym.Env] = {}
        self.policies: dict[tuple, Any] = {}
        self.tables: dict[tuple, bool] = {}

    def policy(self, name: str, params: dict[str, Any], folder: str = "") -> Any:
        from ut3_gym.agents.registry import POLICIES

        if name not in POLICIES:
            return entry_policy(name, params, folder)
        key = (name, json.dumps(params, sort_keys=True, default=repr), folder)
        if key not in self.policies:
            self.policies[key] = entry_policy(name, params, folder)
        return self.policies[key]

    def close(self) -> None:
        for env in self.envs.values():
            env.close()
        self.envs.clear()
        self.policies.clear()
        self.tables.clear()


_SHARED: _Shared | None = None
"""The sharing of the :func:`evaluate` running in this process (None: none, every episode
builds its own policy and env)."""


def _start_sharing() -> None:
    """Start sharing envs and policies in this process (a worker's initializer)."""
    global _SHARED
    _SHARED = _Shared()


@contextmanager
def _sharing() -> Iterator[None]:
    global _SHARED
    outer = _SHARED
    if outer is None:
        _start_sharing()
    try:
        yield
    finally:
        if outer is None and _SHARED is not None:
            _SHARED.close()
            _SHARED = None


def _policy_of(name: str, params: dict[str, Any], folder: str = "") -> Any:
    if _SHARED is None:
        return entry_policy(name, params, folder)
    return _SHARED.policy(name, params, folder)


def _env_key(policy: Any, job: Job) -> tuple:
    kwargs = sorted((getattr(policy, "env_kwargs", {}) or {}).items())
    return (job.task, job.protocol, job.speed, job.length, repr(kwargs))


def _take_env(policy: Any, job: Job) -> gym.Env:
    if _SHARED is not None:
        env = _SHARED.envs.pop(_env_key(policy, job), None)
        if env is not None:
            return env
    return _env_for(policy, job.task, job.protocol, job.speed, job.length)


def _give_back(env: gym.Env, policy: Any, job: Job) -> None:
    u: Any = env.unwrapped
    if _SHARED is not None and u.replay_table is not None:
        _SHARED.envs.setdefault(_env_key(policy, job), env)
    else:
        env.close()


def _uses_table(env: gym.Env, policy: Any, job: Job) -> bool:
    """Whether the job's episode replays a table (else it runs live: its trace is cached)."""
    u: Any = env.unwrapped
    if u.init != "scratch":
        return False
    key = (*_env_key(policy, job), job.stream_seed)
    if _SHARED is not None and key in _SHARED.tables:
        return _SHARED.tables[key]
    found = u.find_table(job.stream_seed) is not None
    if _SHARED is not None:
        _SHARED.tables[key] = found
    return found


@checked
def run_job(
    job: Job, cache_dir: str | Path | None = None, read_only: tuple[str | Path, ...] = ()
) -> pd.DataFrame:
    """One episode's trace. A live episode is read from ``cache_dir`` (or, unchanged, from a
    ``read_only`` cache such as the repository's shipped one) when it was already evaluated;
    otherwise it runs and its trace is written to ``cache_dir`` only (nowhere without one).
    The streaming oracle's decisions are cached in the same way (:func:`_streaming_oracle`)."""
    if cache_dir is not None and os.path.lexists(cache_dir) and not Path(cache_dir).is_dir():
        raise NotADirectoryError(f"run_job: cache_dir {cache_dir} is no folder (traces go in one)")
    trace = _play_job(job, cache_dir, read_only)
    return trace if isinstance(trace, pd.DataFrame) else trace_frame(trace)


def _play_job(
    job: Job, cache_dir: str | Path | None = None, read_only: tuple[str | Path, ...] = ()
) -> pd.DataFrame | Columns:
    """:func:`run_job`'s episode; one that replays a table by column
    (:func:`~ut3_gym.agents.rollout.play`: a DataFrame only if one is read)."""
    policy = _policy_of(job.policy, job.params, job.folder)
    env = _take_env(policy, job)
    # Episodes play the bare env: Gymnasium's checker and order wrappers change no value, and
    # their calls cost more than a table step.
    u: Any = env.unwrapped
    plugin = ":" in job.policy
    before = env_settings(u) if plugin else {}
    try:
        if PROTOCOLS[job.protocol].tables_only:  # no live trace to cache
            player = policy
            cached = PROTOCOLS[job.protocol].cached_oracle
            if job.policy == "oracle" and cached and (cache_dir is not None or read_only):
                player = _streaming_oracle(env, job, cache_dir, read_only)
            return play(u, player, job.stream_seed, seed=job.seed)
        if _uses_table(env, policy, job):
            return play(u, policy, job.stream_seed, seed=job.seed)
        path = None
        if cache_dir is not None or read_only:
            name = f"{job.task}-{job.stream_seed}-{_trace_key(job, env)}.csv"
            path, found = _cached(name, cache_dir, read_only)
            if found is not None:
                # Outcomes do not depend on λ; the reward is re-weighted with the task's λ.
                found["reward"] = -found["abs_rel"].fillna(0.0) - u.lam * found["cost_ms"]
                return found
        trace = rollout(env, policy, job.stream_seed, seed=job.seed)
        if path is not None:
            write_cached_trace(path, trace, job)
        return trace
    except ActionError as err:  # a plugin's act() returned no action: name the entry
        raise ActionError(
            f"entry {job.entry!r} (setting {job.setting}) on {job.task} stream "
            f"{job.stream_seed}: {err}"
        ) from None
    except (Exception, SystemExit, GeneratorExit) as err:  # a plugin's sys.exit() is its error
        if not plugin:
            raise
        raise plugin_error(job, err) from err  # its own or one it caused: one line naming it
    finally:  # an env a plugin changed is never handed to the next entry
        if plugin and (changed := tuple(k for k, v in env_settings(u).items() if before[k] != v)):
            raise plugin_error(job, RuntimeError(), changed)
        _give_back(env, policy, job)


Streams = dict[str, list[int]]
"""Stream seeds per task (a board on other streams than the test split's)."""


def jobs_for(
    entries: list[Entry],
    task_names: list[str],
    protocol: str = "lambda",
    speed: float = 1.0,
    streams: Streams | None = None,
    length: int | None = None,
) -> list[Job]:
    """Every episode of ``entries`` on the test streams of ``task_names`` (or on ``streams``,
    of ``length`` frames; on the streaming board: the settings that can play from tables, see
    :func:`streamable`)."""
    p = PROTOCOLS.lookup(protocol)
    seeds = {t: (streams or {}).get(t, list(get_task(t).seeds.test)) for t in task_names}
    return [
        Job(e.name, e.policy, i, e.settings[i], t, s, seed, e.folder, protocol, speed, length)
        for e in entries
        if protocol in e.protocols
        for i in range(len(e.settings))
        if not p.headline_only or i == e.headline
        if not p.tables_only or streamable(_policy_of(e.policy, e.settings[i], e.folder))
        for t in task_names
        for s in seeds[t]
        for seed in e.seeds
    ]


def _default(e: Entry, name: str) -> Any:
    """The default of the constructor parameter ``name`` of ``e``'s policy (None: none)."""
    import inspect

    try:
        with importable_from(e.folder if ":" in e.policy else None):
            param = inspect.signature(policy_class(e.policy)).parameters.get(name)
    except (ValueError, TypeError, ImportError):
        return None
    return None if param is None or param.default is inspect.Parameter.empty else param.default


def check_ks(entries: list[Entry], task_names: list[str]) -> None:
    """Every setting's ``k`` [TTT steps] must be in the k-set of every task it plays: refused
    before any episode, naming the entry file, the setting and the valid k.

    Raises:
        ValueError: on the first setting whose k a task's actions do not offer.
    """
    for name in task_names:
        ks = tuple(get_task(name).env.ks)
        for e in entries:
            for i, s in enumerate(e.settings):
                k = s.get("k", _default(e, "k"))  # a policy's own default k counts too
                if isinstance(k, int) and not isinstance(k, bool) and k not in ks:
                    raise ValueError(
                        f"entry {e.name!r} ({e.path or 'built in'}), setting {i} "
                        f"({e.label(i)}): k={k} is not an action of task {name!r}; valid k: "
                        f"{', '.join(map(str, ks))}"
                    )


@checked
def evaluate(
    entries: list[Entry],
    task_names: list[str] | None = None,
    engine: str = "local",
    workers: int = 1,
    progress: bool = True,
    cache_dir: str | Path | None = None,
    read_only: tuple[str | Path, ...] | None = None,
    protocol: str = "lambda",
    speed: float = 1.0,
    streams: Streams | None = None,
    length: int | None = None,
) -> tuple[pd.DataFrame, Traces]:
    """Run every job; returns per-episode rows (with the normalized ``score``) and the traces by
    (entry, setting, task, stream, seed) (:class:`Traces`). Live traces, and on the streaming
    board the streaming oracle's decisions, are written to ``cache_dir`` only (no cache: none
    are written); ``read_only`` caches are read (default: :data:`SHIPPED_TRACES` where it
    exists). ``protocol="streaming"`` plays ``UT3StreamRT`` at ``speed`` from the tables.
    ``streams`` and ``length`` replace the test split (:func:`jobs_for`).
    Raises ``ValueError`` before any episode runs when a reference entry (never, oracle) or the
    engine is missing."""
    check_references(entries)
    if task_names is not None and not task_names:  # a string is refused by @checked
        raise ValueError(f"task_names = {task_names!r}; valid: a non-empty list, or None (all)")
    if streams is not None and not all(v for t, v in streams.items() if t in (task_names or [t])):
        raise ValueError(f"streams = {streams!r}: a task of it holds no seed; give it one or more")
    if engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r}; valid: {', '.join(map(repr, ENGINES))}")
    task_names = task_names or list(tasks())
    task_names = [t for t in task_names if streams is None or t in streams]
    if not task_names:
        raise ValueError("no task to play: streams names none of task_names")
    check_ks(entries, task_names)
    cache = str(cache_dir) if cache_dir is not None else None
    if read_only is None:
        read_only = (str(SHIPPED_TRACES),) if SHIPPED_TRACES.is_dir() else ()
    traces = Traces()
    p = PROTOCOLS.lookup(protocol)
    desc = f"{p.name} ×{speed:g}" if p.speeds else "leaderboard"
    with _sharing():
        jobs = jobs_for(entries, task_names, protocol, speed, streams, length)
        bar = tqdm(total=len(jobs), desc=desc, unit="episode", disable=not progress)
        # On Ray an episode comes back as a DataFrame (run_job); elsewhere by column.
        fn = run_job if engine == "ray" else _play_job
        args = [(j, cache, read_only) for j in jobs]
        for i, tr in run_jobs(fn, args, engine, workers, initializer=_start_sharing):
            traces.add(jobs[i], tr)
            bar.update()
        bar.close()
    summary, keys = p.summarize(), ("entry", "setting", "task", "stream_seed", "seed")
    rows = [{**dict(zip(keys, key, strict=True)), **summary(tr)} for key, tr in traces.columns()]
    episodes = normalized_scores(pd.DataFrame(rows))
    return episodes, traces


class Traces(Mapping[TraceKey, pd.DataFrame]):
    """The traces of :func:`evaluate` by (entry, setting, task, stream, seed): a table
    episode's DataFrame is built when it is first read (a board reads a few of thousands;
    building them all would cost more than playing the episodes)."""

    def __init__(self) -> None:
        self._traces: dict[TraceKey, pd.DataFrame | Columns] = {}

    def add(self, job: Job, trace: pd.DataFrame | Columns) -> None:
        self._traces[(job.entry, job.setting, job.task, job.stream_seed, job.seed)] = trace

    def columns(self) -> Iterator[tuple[TraceKey, pd.DataFrame | Columns]]:
        """Every trace as played: a DataFrame or its columns (no DataFrame built)."""
        return iter(self._traces.items())

    def __getitem__(self, key: TraceKey) -> pd.DataFrame:
        trace = self._traces[key]
        if not isinstance(trace, pd.DataFrame):
            trace = self._traces[key] = trace_frame(trace)
        return trace

    def __iter__(self) -> Iterator[TraceKey]:
        return iter(self._traces)

    def __len__(self) -> int:
        return len(self._traces)
