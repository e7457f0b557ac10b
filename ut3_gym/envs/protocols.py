"""The protocols: how an episode prices compute, one registry record each (:data:`PROTOCOLS`).

A record says everything the rest of the package needs to know about a protocol: its env id
family and entry point, the keyword arguments its ids add, whether Gymnasium may check it,
whether it plays on the leaderboard (and then its summary function and board section) and
which env method gives its exact oracle. Registration, SB3 training, evaluation, entries, the
CLI and the docs all read this table; adding a protocol is one module with its env and one
:func:`register_protocol` call. Functions of higher layers (the board's summary) are named as
``"package.module:attr"`` and imported when used, as Gymnasium resolves an ``entry_point``, so
spawned and Ray workers find them too.
"""

from __future__ import annotations

import importlib
import inspect
import re
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

from ut3_gym._internal.registry import Registry
from ut3_gym._internal.schema import check_call


@dataclass(frozen=True)
class Protocol:
    """One protocol: an env id family and its place on the board."""

    name: str
    """The protocol's name (an entry's ``protocols``, ``train-scheduler --protocol``)."""
    id_prefix: str
    """Its ids are ``<id_prefix>-<Task>-v0``."""
    entry_point: str
    """``"module:Class"`` of its env."""
    description: str
    kwargs: dict[str, Any] = field(default_factory=dict)
    """Keyword arguments its ids add (e.g. ``{"cost": "measured"}``)."""
    nondeterministic: bool = False
    """Registered as nondeterministic (Gymnasium's flag)."""
    env_checker: bool = True
    """Gymnasium's passive checker wraps it (off for a vector reward)."""
    board: bool = False
    """Played on the leaderboard (then ``summary`` and ``section`` are set)."""
    summary: str = ""
    """``"module:function"`` summarizing one episode's trace for the board."""
    section: str = ""
    """The board's section title for this protocol."""
    oracle: str = "optimal_actions"
    """The env method that returns the exact oracle's actions for the current episode."""
    board_kwargs: dict[str, Any] = field(default_factory=dict)
    """Keyword arguments of the board's envs (besides ``split="test"``)."""
    speeds: bool = False
    """The board plays it at each of several device speeds (``speed=``)."""
    tables_only: bool = False
    """It steps from tables only on the board: settings that need the live network (warm
    init) sit it out, and no live trace is cached."""
    cached_oracle: bool = False
    """The board caches its oracle's decisions (an exact program of seconds per stream)."""
    headline_only: bool = False
    """The board plays each entry's headline setting only (its sections show no other; the
    main job's time budget)."""
    columns: tuple[tuple[str, int], ...] = ()
    """The board section's columns after rank, entry and setting: (summary column, digits);
    the section's statistics are computed for these (``score``, ``score_iqm`` and ``regret``
    come from the return)."""
    about: str = ""
    """The board section's opening paragraph: what the clock prices and how."""

    def env_id(self, task: str) -> str:
        """``<id_prefix>-<task>-v0``; a ``ValueError`` for a ``task`` that is no task name
        (:func:`~ut3_gym.tasks.spec.check_task_name`)."""
        from ut3_gym.tasks.spec import check_task_name

        return f"{self.id_prefix}-{check_task_name(task)}-v0"

    def env_class(self) -> type:
        """The env class (imported on first use); a ``TypeError`` unless it is a Gymnasium
        env class."""
        import gymnasium as gym

        cls = resolve(self.entry_point)
        if not (isinstance(cls, type) and issubclass(cls, gym.Env)):
            raise TypeError(f"protocol {self.name!r}: {self.entry_point} is no Gymnasium env")
        return cls

    def summarize(self) -> Any:
        """The board's summary function (imported on first use)."""
        if not self.summary:
            raise ValueError(f"protocol {self.name!r} is not played on the board")
        return resolve(self.summary)

    def __hash__(self) -> int:
        return hash(self.name)


def resolve(ref: str) -> Any:
    """The object a ``"package.module:attr"`` reference names."""
    module, _, attr = ref.partition(":")
    return getattr(importlib.import_module(module), attr)


PROTOCOLS: Registry[Protocol] = Registry("protocol")
"""Every protocol by name, in registration order."""


_NAME = re.compile(r"[a-z][a-z0-9_]{0,31}")
_PREFIX = re.compile(r"[A-Za-z][A-Za-z0-9]{0,39}")
_REF = re.compile(r"[A-Za-z_][\w.]*:[A-Za-z_]\w*")
_OWN_REGISTERED = False
"""True once the package's own protocols are registered (theirs resolve as it imports)."""


def register_protocol(protocol: Protocol) -> Protocol:
    """Add ``protocol`` to :data:`PROTOCOLS` (then ``register_envs`` gives it ids per task).

    Raises:
        ValueError: a record that is no :class:`Protocol`, a name or id prefix outside its
            pattern, an id prefix another protocol has, a malformed ``module:attr`` reference,
            or a board protocol without its summary.
    """
    if not isinstance(protocol, Protocol):
        raise ValueError(f"a protocol is a Protocol record, got {type(protocol).__name__}")
    p = protocol
    problems = [
        f"name {p.name!r} must match {_NAME.pattern}"
        if not (isinstance(p.name, str) and _NAME.fullmatch(p.name))
        else "",
        f"id_prefix {p.id_prefix!r} must match {_PREFIX.pattern}"
        if not (isinstance(p.id_prefix, str) and _PREFIX.fullmatch(p.id_prefix))
        else "",
        f"entry_point {p.entry_point!r} must read 'module:Class'"
        if not (isinstance(p.entry_point, str) and _REF.fullmatch(p.entry_point))
        else "",
        f"summary {p.summary!r} must read 'module:function'"
        if p.board and not (isinstance(p.summary, str) and _REF.fullmatch(p.summary))
        else "",
    ]
    prefix = str(p.id_prefix).lower()  # ids that differ only in case are one id to a reader
    taken = [
        q.name for q in PROTOCOLS.values() if q.id_prefix.lower() == prefix and q.name != p.name
    ]
    if taken:
        problems.append(f"id_prefix {p.id_prefix!r} is taken by protocol {taken[0]!r}")
    if p.board and not (isinstance(p.section, str) and p.section):
        problems.append("a board protocol names its board section")
    problems = [x for x in problems if x]
    if problems:
        raise ValueError(f"protocol {p.name!r} refused: {'; '.join(problems)}")
    # Every field of its type ("false" is no boolean, a list no kwargs), and an entry point
    # that is a Gymnasium env class (imported here, as gym.make would).
    check_call(Protocol, {f.name: getattr(p, f.name) for f in fields(p)}, f"protocol {p.name!r}")
    if _OWN_REGISTERED or not p.entry_point.startswith("ut3_gym."):
        _check_references(p)  # the package's own resolve as it imports, later
    return PROTOCOLS.register(protocol)


def init_keywords(env_class: type) -> list[str]:
    """Every ``__init__`` keyword of a package env class and its package bases (a clock's
    ``speed`` as well as the λ env's)."""
    valid: list[str] = []
    for cls in env_class.__mro__:
        if "__init__" in vars(cls) and cls.__module__.startswith("ut3_gym"):
            params = inspect.signature(vars(cls)["__init__"]).parameters
            skip = ("self", "unknown", "kwargs")
            valid += [p for p in params if p not in skip and p not in valid]
    return valid


def _check_references(p: Protocol) -> None:
    """What a protocol names exists: its env class, the class's ``oracle`` method, its board
    summary function, and its (board) keyword arguments fit the class (a protocol naming
    ``oracle="nonexistent"`` or ``kwargs={"lam": "x"}`` had joined the board and failed only
    when played)."""
    try:
        cls = p.env_class()
        summary = p.summarize() if p.board else None
    except (ImportError, AttributeError, TypeError) as err:
        raise ValueError(f"protocol {p.name!r} refused: {err}") from None
    if not callable(getattr(cls, p.oracle, None)):
        raise ValueError(
            f"protocol {p.name!r} refused: oracle {p.oracle!r} is no method of {p.entry_point}"
        )
    if summary is not None and not callable(summary):
        raise ValueError(f"protocol {p.name!r} refused: summary {p.summary!r} is not callable")
    for name in ("kwargs", "board_kwargs"):
        check_call(cls, getattr(p, name), f"protocol {p.name!r} {name}")
        given = getattr(p, name)
        unknown = sorted(set(given) - set(init_keywords(cls))) if isinstance(given, dict) else []
        if unknown and cls.__module__.startswith("ut3_gym"):  # its **kwargs refuses them later
            raise ValueError(
                f"protocol {p.name!r} {name}: unknown arguments {unknown}; valid: "
                f"{init_keywords(cls)}"
            )


def board_protocols() -> list[Protocol]:
    """The protocols the leaderboard plays, in registration order."""
    return [p for p in PROTOCOLS.values() if p.board]


def board_protocol_names() -> list[str]:
    """The names of :func:`board_protocols`."""
    return [p.name for p in board_protocols()]


def env_id_of(cls: type, task: str, given: Mapping[str, Any]) -> str | None:
    """The id of ``task`` under the protocol an env of class ``cls`` built with keyword
    arguments ``given`` plays (the record whose entry point is ``cls`` and whose id keywords
    ``given`` holds, the most specific first); ``None`` for a class no protocol names."""
    ref = f"{cls.__module__}:{cls.__name__}"
    matches = [
        p
        for p in PROTOCOLS.values()
        if p.entry_point == ref and all(given.get(k) == v for k, v in p.kwargs.items())
    ]
    matches.sort(key=lambda p: -len(p.kwargs))
    return matches[0].env_id(task) if matches else None


def observation_fields() -> dict[str, tuple[str, ...]]:
    """The observation fields (its env class's ``obs_names``) of every protocol, by name."""
    return {name: tuple(getattr(p.env_class(), "obs_names", ())) for name, p in PROTOCOLS.items()}


def board_protocol(name: str) -> str:
    """``name`` if the board plays that protocol; else a ``ValueError`` naming the valid ones
    (a schema validator of entries' ``protocols`` and ``train-scheduler --protocol``)."""
    valid = board_protocol_names()
    if name not in valid:
        raise ValueError(f"{name!r} is not a protocol the board plays; valid: {valid}")
    return name


register_protocol(
    Protocol(
        name="lambda",
        id_prefix="UT3Stream",
        entry_point="ut3_gym.envs.lam:UT3StreamEnv",
        description="one step a frame; reward −abs_rel − λ·cost_ms from a device profile",
        board=True,
        summary="ut3_gym.leaderboard.statistics:summarize",
        section="λ protocol",
    )
)
register_protocol(
    Protocol(
        name="measured",
        id_prefix="UT3StreamMeasured",
        entry_point="ut3_gym.envs.lam:UT3StreamEnv",
        description="the λ protocol charging the measured wall-clock (runs live)",
        kwargs={"cost": "measured"},
        nondeterministic=True,
    )
)
register_protocol(
    Protocol(
        name="streaming",
        id_prefix="UT3StreamRT",
        entry_point="ut3_gym.envs.streaming:UT3StreamRTEnv",
        description="latest output: a real clock, frames scored at their deadline, stale depth",
        board=True,
        summary="ut3_gym.leaderboard.statistics:summarize_streaming",
        section="streaming protocol",
        board_kwargs={"backend": "table"},
        speeds=True,
        tables_only=True,
        cached_oracle=True,
    )
)
register_protocol(
    Protocol(
        name="mo",
        id_prefix="UT3StreamMO",
        entry_point="ut3_gym.envs.multi_objective:UT3StreamMOEnv",
        description="the λ protocol with the reward vector [−abs_rel, −cost_ms] (MO-Gymnasium)",
        env_checker=False,  # Gymnasium's checker expects a scalar reward
    )
)
_CLOCK_COLUMNS = (("score", 3), ("score_iqm", 3), ("regret", 4))
"""Every clock section's first columns: the normalized score, its IQM, the regret per frame."""

register_protocol(
    Protocol(
        name="async",
        id_prefix="UT3StreamAsync",
        entry_point="ut3_gym.envs.asynchronous:UT3StreamAsyncEnv",
        description="latest model: inference on every frame with the newest published weights "
        "while an adapter runs TTT beside it",
        board=True,
        summary="ut3_gym.leaderboard.statistics:summarize",
        section="asynchronous adaptation",
        board_kwargs={"backend": "table"},
        tables_only=True,
        cached_oracle=True,
        headline_only=True,
        columns=(*_CLOCK_COLUMNS, ("abs_rel", 3), ("a1", 3), ("ttt_fraction", 2)),
        about="`UT3StreamAsync-<Task>-v0`: every frame is inferred at once with the newest "
        "published weights while one adapter (90 % of the device; inference has priority) "
        "runs TTT beside it and publishes the adapted weights when done; a TTT request while "
        "it is busy is a skip. Compute costs how long old weights stay in use. Reward: "
        "−abs_rel per frame.",
    )
)
register_protocol(
    Protocol(
        name="miss",
        id_prefix="UT3StreamMiss",
        entry_point="ut3_gym.envs.miss:UT3StreamMissEnv",
        description="deadline misses: the streaming clock, a frame served only by an output "
        "of its own published by its deadline",
        board=True,
        summary="ut3_gym.envs.miss:summarize_miss",
        section="deadline misses",
        board_kwargs={"backend": "table"},
        tables_only=True,
        cached_oracle=True,
        headline_only=True,
        columns=(
            *_CLOCK_COLUMNS,
            ("system_a1", 3),
            ("served_a1", 3),
            ("served_abs_rel", 3),
            ("availability", 3),
            ("ttt_fraction", 2),
        ),
        about="`UT3StreamMiss-<Task>-v0`: the streaming clock (×1), where a frame counts only "
        "if an output of that frame is published by its deadline; a stale depth map of an "
        "earlier frame is a miss. System a1 scores a miss as 0 (the reward); served a1 and "
        "abs_rel are over the served frames; availability is the served fraction.",
    )
)
register_protocol(
    Protocol(
        name="budget",
        id_prefix="UT3StreamBudget",
        entry_point="ut3_gym.envs.budget:UT3StreamBudgetEnv",
        description="a compute budget: adaptation overhead paid from a fixed budget per "
        "episode (20 % of frames at TTT-16), then masked",
        board=True,
        summary="ut3_gym.leaderboard.statistics:summarize",
        section="budget 20 %",
        board_kwargs={"backend": "table"},
        tables_only=True,
        cached_oracle=True,
        headline_only=True,
        columns=(*_CLOCK_COLUMNS, ("abs_rel", 3), ("a1", 3), ("ttt_fraction", 2)),
        about="`UT3StreamBudget-<Task>-v0`: one step a frame as the λ protocol, without a λ: "
        "adaptation's overhead is paid from a budget of device time per episode, the cost of "
        "TTT-16 on 20 % of the frames (chosen a priori); an action it cannot pay is a skip. "
        "Reward: −abs_rel per frame.",
    )
)
register_protocol(
    Protocol(
        name="budget_low",
        id_prefix="UT3StreamBudgetLow",
        entry_point="ut3_gym.envs.budget:UT3StreamBudgetEnv",
        description="the budget protocol with the cost of TTT-16 on 5 % of frames",
        kwargs={"budget_frames": 0.05},
        board=True,
        summary="ut3_gym.leaderboard.statistics:summarize",
        section="budget 5 %",
        board_kwargs={"backend": "table"},
        tables_only=True,
        cached_oracle=True,
        headline_only=True,
        columns=(*_CLOCK_COLUMNS, ("abs_rel", 3), ("a1", 3), ("ttt_fraction", 2)),
        about="`UT3StreamBudgetLow-<Task>-v0`: the budget protocol with a budget of TTT-16 on "
        "5 % of the frames (chosen a priori).",
    )
)
_OWN_REGISTERED = True
