"""The leaderboard: every competitor entry × every task × its test streams × seeds.

Entries are TOML files in ``policies/`` (see the README, *Adding a competitor*). Episodes run
from the shipped tables (microseconds per step) and live where no table exists (warm init);
live traces are cached with a manifest, as tables are, so a rerun recomputes only what a changed
entry, checkpoint or task invalidates. Statistics: per task and overall, the mean over episodes
with 95 % stratified-bootstrap confidence intervals (rliable's method: episodes resampled within
each task; seeded). The normalized score of an episode is (R − R_never) / (R_oracle − R_never)
on the same stream.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import os
import time
import tomllib
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pandas as pd
from tqdm import tqdm

from ut3_gym.io import atomic_write, ray_module, sha256_file
from ut3_gym.policies import make_policy
from ut3_gym.registration import env_id
from ut3_gym.rollout import rollout
from ut3_gym.tasks import POLICIES_DIR, get_task, tasks

ROOT = Path(__file__).resolve().parent.parent
BOARD_DIR = ROOT / "leaderboard"
TRACE_CACHE = BOARD_DIR / "traces"
N_BOOT = 2000
SUMMARY = ("abs_rel", "rmse", "a1", "ms_per_frame", "ttt_fraction", "return", "score")


@dataclass(frozen=True)
class Entry:
    """A competitor: a policy and the settings it sweeps."""

    name: str
    policy: str
    settings: tuple[dict[str, Any], ...]
    seeds: tuple[int, ...] = (0,)
    headline: int = 0
    """Index of the setting shown in the headline table (chosen a priori, not on test)."""
    description: str = ""
    bound: bool = False
    """An upper bound (the oracle), shown but not ranked."""
    path: str = ""

    def label(self, i: int) -> str:
        s = self.settings[i]
        return ", ".join(f"{k}={v}" for k, v in s.items()) or "-"


def _beside(params: dict[str, Any], folder: Path) -> dict[str, Any]:
    value = params.get("path")
    if isinstance(value, str) and not Path(value).is_absolute() and (folder / value).is_file():
        params["path"] = str((folder / value).resolve())
    return params


def load_entries(directory: str | Path | None = None) -> list[Entry]:
    """Every ``*.toml`` entry in ``directory`` (default: the repository's ``policies/``)."""
    d = Path(directory) if directory is not None else POLICIES_DIR
    entries = []
    for path in sorted(d.glob("*.toml")):
        with open(path, "rb") as f:
            raw = tomllib.load(f)
        allowed = {"name", "policy", "params", "seeds", "headline", "description", "bound"}
        unknown = set(raw) - allowed
        if unknown:
            raise ValueError(f"{path}: unknown keys {sorted(unknown)}; valid: {sorted(allowed)}")
        if "name" not in raw or "policy" not in raw:
            raise ValueError(f"{path}: an entry needs 'name' and 'policy'")
        params = raw.get("params", [{}])
        if isinstance(params, dict):
            params = [params]
        if d.resolve() != POLICIES_DIR.resolve():
            # A file named by a relative ``path`` (a trained model) lives next to its entry.
            params = [_beside(dict(p), path.parent) for p in params]
        entry = Entry(
            name=str(raw["name"]),
            policy=str(raw["policy"]),
            settings=tuple(dict(p) for p in params),
            seeds=tuple(int(s) for s in raw.get("seeds", [0])),
            headline=int(raw.get("headline", 0)),
            description=str(raw.get("description", "")),
            bound=bool(raw.get("bound", False)),
            path=str(path),
        )
        if not 0 <= entry.headline < len(entry.settings):
            raise ValueError(f"{path}: headline {entry.headline} is not a setting index")
        make_policy(entry.policy, **entry.settings[0])  # fail early on a bad entry
        entries.append(entry)
    names = [e.name for e in entries]
    if len(set(names)) != len(names):
        raise ValueError(f"duplicate entry names in {d}: {names}")
    return entries


@dataclass(frozen=True)
class Job:
    entry: str
    policy: str
    setting: int
    params: dict[str, Any] = field(hash=False)
    task: str = ""
    stream_seed: int = 0
    seed: int = 0


def _env_for(policy: Any, task: str) -> gym.Env:
    kwargs = dict(getattr(policy, "env_kwargs", {}) or {})
    return gym.make(env_id(task), split="test", **kwargs)


def _policy_code(name: str) -> str:
    """Hash of the policy class's source: a changed policy invalidates its cached traces."""
    import inspect

    from ut3_gym.policies import POLICIES

    cls = POLICIES.get(name)
    if cls is None:
        module, _, attr = name.partition(":")
        cls = getattr(importlib.import_module(module), attr)
    try:
        src = inspect.getsource(cls)
    except (OSError, TypeError):
        src = name
    return hashlib.sha256(src.encode()).hexdigest()[:12]


def _trace_key(job: Job, env: gym.Env) -> str:
    u: Any = env.unwrapped
    key: dict[str, Any] = {}
    model = job.params.get("path")
    if isinstance(model, str) and Path(model).is_file():
        key["model_sha256"] = sha256_file(Path(model))  # a retrained model invalidates its traces
    blob = json.dumps(
        {
            **key,
            "policy": job.policy,
            "policy_code": _policy_code(job.policy),
            "params": job.params,
            "task": u.spec_task.stream_digest(),
            "ks": list(u.ks),
            "stream_seed": job.stream_seed,
            "seed": job.seed,
            "length": u.length,
            "init": u.init,
            "checkpoint": u.source.sha256,
            "ttt": u.ttt_config.digest(),
            "profile": u.profile.to_json(),
        },
        sort_keys=True,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def run_job(job: Job, cache_dir: str | None = None) -> pd.DataFrame:
    """One episode's trace, from the cache when a live episode was already evaluated."""
    policy = make_policy(job.policy, **job.params)
    env = _env_for(policy, job.task)
    u: Any = env.unwrapped
    uses_table = u.init == "scratch" and u.find_table(job.stream_seed) is not None
    cache = Path(cache_dir) if cache_dir else TRACE_CACHE
    path = None
    if not uses_table:
        path = cache / f"{job.task}-{job.stream_seed}-{_trace_key(job, env)}.csv"
        if path.is_file() and path.with_suffix(".json").is_file():
            manifest = json.loads(path.with_suffix(".json").read_text())
            if manifest.get("sha256") == sha256_file(path):
                for used in (path, path.with_suffix(".json")):
                    os.utime(used)  # marks the file as in use (see prune_traces)
                trace = pd.read_csv(path)
                # Outcomes do not depend on λ; the reward is re-weighted with the task's λ.
                trace["reward"] = -trace["abs_rel"].fillna(0.0) - u.lam * trace["cost_ms"]
                return trace
    trace = rollout(env, policy, job.stream_seed, seed=job.seed)
    env.close()
    if path is not None:
        atomic_write(path, lambda f: f.write(trace.to_csv(index=False).encode()))
        manifest = {"job": {**job.__dict__}, "sha256": sha256_file(path)}
        path.with_suffix(".json").write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    return trace


def _summarize(trace: pd.DataFrame) -> dict[str, float]:
    return {
        "abs_rel": float(trace["abs_rel"].mean()),
        "rmse": float(trace["rmse"].mean()),
        "a1": float(trace["a1"].mean()),
        "ms_per_frame": float(trace["cost_ms"].mean()),
        "ttt_fraction": float((trace["k"] > 0).mean()),
        "return": float(trace["reward"].sum()),
    }


def stratified_bootstrap_ci(
    values: np.ndarray, strata: np.ndarray, n_boot: int = N_BOOT, seed: int = 0
) -> tuple[float, float, float]:
    """Mean of per-stratum means and its 95 % CI, resampling within each stratum."""
    rng = np.random.default_rng(seed)
    groups = [values[strata == s] for s in np.unique(strata)]
    point = float(np.mean([g.mean() for g in groups]))
    boots = np.zeros(n_boot)
    for g in groups:
        idx = rng.integers(0, len(g), size=(n_boot, len(g)))
        boots += g[idx].mean(axis=1)
    boots /= len(groups)
    lo, hi = np.percentile(boots, [2.5, 97.5])
    return point, float(lo), float(hi)


def evaluate(
    entries: list[Entry],
    task_names: list[str] | None = None,
    engine: str = "local",
    workers: int = 1,
    progress: bool = True,
    cache_dir: str | None = None,
) -> tuple[pd.DataFrame, dict[tuple[str, int, str, int, int], pd.DataFrame]]:
    """Run every job; returns per-episode rows and the traces by (entry, setting, task, stream,
    seed)."""
    task_names = task_names or list(tasks())
    jobs = [
        Job(e.name, e.policy, i, e.settings[i], t, s, seed)
        for e in entries
        for i in range(len(e.settings))
        for t in task_names
        for s in get_task(t).seeds.test
        for seed in e.seeds
    ]
    traces: dict[tuple[str, int, str, int, int], pd.DataFrame] = {}
    bar = tqdm(total=len(jobs), desc="leaderboard", unit="episode", disable=not progress)
    if engine == "ray":
        ray = ray_module()
        remote = ray.remote(run_job)
        results = ray.get([remote.remote(j, cache_dir) for j in jobs])
        for j, tr in zip(jobs, results, strict=True):
            traces[(j.entry, j.setting, j.task, j.stream_seed, j.seed)] = tr
            bar.update()
    elif engine == "local" and workers > 1:
        import multiprocessing

        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            for j, tr in zip(jobs, pool.map(run_job, jobs, [cache_dir] * len(jobs)), strict=True):
                traces[(j.entry, j.setting, j.task, j.stream_seed, j.seed)] = tr
                bar.update()
    elif engine == "local":
        for j in jobs:
            traces[(j.entry, j.setting, j.task, j.stream_seed, j.seed)] = run_job(j, cache_dir)
            bar.update()
    else:
        raise ValueError(f"unknown engine {engine!r}; valid: 'local', 'ray'")
    bar.close()
    rows = []
    for (name, i, task, stream, seed), tr in traces.items():
        rows.append(
            {
                "entry": name,
                "setting": i,
                "task": task,
                "stream_seed": stream,
                "seed": seed,
                **_summarize(tr),
            }
        )
    episodes = pd.DataFrame(rows)
    never = episodes[episodes["entry"] == "never"].groupby(["task", "stream_seed"])["return"].mean()
    best = episodes[episodes["entry"] == "oracle"].groupby(["task", "stream_seed"])["return"].mean()
    if never.empty or best.empty:
        raise ValueError("the board needs the 'never' and 'oracle' entries for normalization")
    key = list(zip(episodes["task"], episodes["stream_seed"], strict=True))
    r_never = np.array([never[k] for k in key])
    r_best = np.array([best[k] for k in key])
    span = r_best - r_never
    episodes["score"] = np.where(
        np.abs(span) > 1e-12,
        (episodes["return"] - r_never) / np.where(np.abs(span) > 1e-12, span, 1.0),
        0.0,
    )
    return episodes, traces


def aggregate(episodes: pd.DataFrame, seed: int = 0) -> pd.DataFrame:
    """Per (entry, setting) and task, and ``overall``: means with 95 % bootstrap CIs.

    ``overall`` pools the *shifted* tasks (stratified by task). ``Clear`` is the control: its
    oracle barely beats never (adaptation should not pay there), so its normalized score has a
    near-zero denominator and is reported on its own row only.
    """
    shifted = {t for t in episodes["task"].unique() if get_task(t).shift != "none"}
    rows = []
    for (name, i), g in episodes.groupby(["entry", "setting"], sort=False):
        pooled = g[g["task"].isin(shifted)] if shifted else g
        for task, gt in [*g.groupby("task", sort=False), ("overall", pooled)]:
            row: dict[str, Any] = {"entry": name, "setting": i, "task": task, "episodes": len(gt)}
            strata = gt["task"].to_numpy()
            for col in SUMMARY:
                point, lo, hi = stratified_bootstrap_ci(gt[col].to_numpy(float), strata, seed=seed)
                row[col], row[f"{col}_lo"], row[f"{col}_hi"] = point, lo, hi
            rows.append(row)
    return pd.DataFrame(rows)


def _fmt(row: pd.Series, col: str, digits: int = 3) -> str:
    return f"{row[col]:.{digits}f} [{row[col + '_lo']:.{digits}f}, {row[col + '_hi']:.{digits}f}]"


def write_board(entries: list[Entry], table: pd.DataFrame, out_dir: Path, wall_s: float) -> Path:
    """``LEADERBOARD.md``: the headline setting of each entry, per task and overall."""
    by_name = {e.name: e for e in entries}
    head = table[
        [by_name[n].headline == s for n, s in zip(table["entry"], table["setting"], strict=True)]
    ]
    lines = [
        "# ut3-gym leaderboard",
        "",
        "Generated by `python leaderboard/run.py` (the same as `ut3-gym leaderboard`) from the",
        f"shipped tables and trace cache in {wall_s:.0f} s. Each cell: mean over the task's test",
        "streams with a 95 % stratified-bootstrap CI. Score: (R − R_never) / (R_oracle − R_never)",
        "on the same stream (never = 0, oracle = 1); the oracle is clairvoyant (an upper bound,",
        "not ranked). `overall` pools the shifted tasks; on `Clear`, the control, the oracle",
        "barely beats never, so its scores have a near-zero denominator (read its abs_rel and",
        "TTT fraction instead). The setting shown per entry is its a-priori headline setting;",
        "every setting is in `results.csv` and on the Pareto plot. Reward: −abs_rel − λ·cost_ms",
        "with each task's λ (`envs/*.toml`) and the reference device profile.",
        "",
        "![Pareto fronts](pareto.png)",
        "",
        "![Timeline](timeline.png)",
        "",
    ]
    for task in [*sorted(set(head["task"]) - {"overall"}), "overall"]:
        g = head[head["task"] == task].sort_values("score", ascending=False)
        lines += [
            f"## {task}",
            "",
            "| rank | entry | setting | score | abs_rel | rmse | a1 | ms/frame | TTT fraction "
            "| return |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        rank = 0
        for _, r in g.iterrows():
            e = by_name[r["entry"]]
            rank_s = "bound" if e.bound else str(rank := rank + 1)
            lines.append(
                f"| {rank_s} | {e.name} | {e.label(int(r['setting']))} | {_fmt(r, 'score')} | "
                f"{_fmt(r, 'abs_rel')} | {_fmt(r, 'rmse', 2)} | {_fmt(r, 'a1')} | "
                f"{_fmt(r, 'ms_per_frame', 0)} | {_fmt(r, 'ttt_fraction', 2)} | "
                f"{_fmt(r, 'return', 2)} |"
            )
        lines.append("")
    lines += ["## Entries", ""]
    lines += [f"- **{e.name}** (`{e.policy}`): {e.description}" for e in entries]
    path = out_dir / "LEADERBOARD.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def plot_pareto(entries: list[Entry], table: pd.DataFrame, out: Path) -> Path:
    """abs_rel against ms per frame per task; each entry's sweep is one curve."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    task_names = [t for t in table["task"].unique() if t != "overall"]
    fig, axes = plt.subplots(
        1, len(task_names), figsize=(3.4 * len(task_names), 3.2), dpi=130, squeeze=False
    )
    for ax, task in zip(axes[0], task_names, strict=True):
        g = table[table["task"] == task]
        for n, e in enumerate(entries):
            ge = g[g["entry"] == e.name].sort_values("ms_per_frame")
            if ge.empty:
                continue
            style = {"marker": "*", "ms": 9, "ls": "none"} if e.bound else {"marker": "o", "ms": 3}
            color = entry_color(n)
            ax.plot(ge["ms_per_frame"], ge["abs_rel"], label=e.name, color=color, **style)
        ax.set_xscale("log")
        ax.set_title(task, fontsize=9)
        ax.set_xlabel("ms per frame (device profile)", fontsize=8)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("abs_rel")
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=7, frameon=False)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    fig.savefig(out)
    plt.close(fig)
    return out


def entry_color(index: int) -> tuple[float, float, float, float]:
    """The colour of the ``index``-th entry on every plot: tab20, distinct up to 20 entries
    (tab10's cycle repeats at the 11th)."""
    import matplotlib

    return matplotlib.colormaps["tab20"](index % 20)


def plot_timeline(
    traces: dict[tuple[str, int, str, int, int], pd.DataFrame],
    entries: list[Entry],
    task: str,
    stream_seed: int,
    out: Path,
) -> Path:
    """One stream: intensity, frame entropy, keyframes and abs_rel per policy (Figure 6)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    chosen = [e for e in entries if (e.name, e.headline, task, stream_seed, e.seeds[0]) in traces]
    fig, axes = plt.subplots(
        3, 1, figsize=(8, 5.5), dpi=130, sharex=True, gridspec_kw={"height_ratios": [1, 1.2, 1.6]}
    )
    base = traces[(chosen[0].name, chosen[0].headline, task, stream_seed, chosen[0].seeds[0])]
    axes[0].plot(base["frame"], base["intensity"], color="tab:blue")
    axes[0].set_ylabel("intensity s")
    for i, e in enumerate(chosen):
        tr = traces[(e.name, e.headline, task, stream_seed, e.seeds[0])]
        color = entry_color(entries.index(e))  # as on the Pareto plot
        axes[1].plot(tr["frame"], tr["entropy_mean_z"], color=color, lw=1, label=e.name)
        keys = tr["frame"][tr["k"] > 0]
        axes[1].scatter(keys, np.full(len(keys), -1.5 - 0.5 * i), marker="|", color=color, s=25)
        axes[2].plot(tr["frame"], tr["abs_rel"], color=color, lw=1, label=e.name)
    axes[1].set_ylabel("entropy (z) / keyframes")
    axes[2].set_ylabel("abs_rel")
    axes[2].set_xlabel("frame")
    axes[2].legend(fontsize=6, ncol=3)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(f"{task} stream {stream_seed}: what each scheduler saw and did", fontsize=9)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return out


def run_leaderboard(
    out_dir: str | Path | None = None,
    policies_dir: str | Path | None = None,
    task_names: list[str] | None = None,
    engine: str = "local",
    workers: int = 1,
    progress: bool = True,
    timeline: tuple[str, int] = ("Night", 1),
) -> pd.DataFrame:
    """Evaluate every entry and write ``LEADERBOARD.md``, ``results.csv`` and the plots.

    The full default board (no folder or task overrides) also prunes the trace cache of traces
    it no longer uses (:func:`prune_traces`)."""
    t0 = time.perf_counter()
    start = time.time() - 1.0  # file-system timestamps may be coarser than time.time()
    out = Path(out_dir) if out_dir is not None else BOARD_DIR
    out.mkdir(parents=True, exist_ok=True)
    entries = load_entries(policies_dir)
    episodes, traces = evaluate(entries, task_names, engine, workers, progress)
    table = aggregate(episodes)
    table.insert(
        2,
        "params",
        [
            json.dumps(next(e for e in entries if e.name == n).settings[s])
            for n, s in zip(table["entry"], table["setting"], strict=True)
        ],
    )
    table.to_csv(out / "results.csv", index=False, float_format="%.6g")
    episodes.to_csv(out / "episodes.csv", index=False, float_format="%.6g")
    plot_pareto(entries, table, out / "pareto.png")
    task, seed = timeline
    if task in set(episodes["task"]):
        plot_timeline(traces, entries, task, seed, out / "timeline.png")
    write_board(entries, table, out, time.perf_counter() - t0)
    if out_dir is None and policies_dir is None and task_names is None:
        prune_traces(TRACE_CACHE, before=start)
    return table


def prune_traces(cache: Path, before: float) -> list[Path]:
    """Delete cached traces not used since ``before`` (a ``time.time()``): after a full board
    every trace still valid was read or written, so the rest belong to changed entries,
    checkpoints, profiles or tasks. Returns the deleted files."""
    gone = []
    for path in sorted(cache.glob("*.csv")) + sorted(cache.glob("*.json")):
        if path.stat().st_mtime < before:
            path.unlink()
            gone.append(path)
    return gone
