"""The Gymnasium environment: one step is one frame of a drifting stream."""

from __future__ import annotations

import bisect
import time
from collections.abc import Mapping
from typing import TYPE_CHECKING, Annotated, Any, Literal

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from pydantic import Field

from ut3_gym._internal.schema import BOUNDS, check_call, validate
from ut3_gym.envs.common import (
    LAM,
    OBS_NAMES,
    SINCE_CAP,
    Z_MAX,
    EnvConfig,
    ResetOptions,
    action_index,
    check_can_step,
    check_id_task,
    check_settings,
    check_source,
    refuse_unknown,
    reset_seed,
    resolve_ttt,
    split_seeds,
    task_name,
)
from ut3_gym.envs.replays import Replays
from ut3_gym.metrics import METRIC_NAMES
from ut3_gym.model.checkpoint import SourceModel
from ut3_gym.model.inference import apply_threads
from ut3_gym.replay.live import Backend, Label, LiveBackend
from ut3_gym.tasks import TaskSpec, get_task
from ut3_gym.ttt.cost import DeviceProfile, load_profile
from ut3_gym.ttt.engine import TTTConfig
from ut3_gym.viz.env_render import Rendering
from ut3_gym.world.lazy import LazyStream
from ut3_gym.world.stream import Stream, make_stream

if TYPE_CHECKING:
    from pathlib import Path

    from ut3_gym.replay.tables import Table, TableKey


class UT3StreamEnv(Replays, Rendering, gym.Env[np.ndarray, np.int64]):
    """
    ## Description

    A camera drives through a stream whose domain drifts (day → night, clear → fog, clear →
    rain). A monocular depth network with UT³'s uncertainty head predicts depth on every frame;
    the agent is the *scheduler* that decides, frame by frame, whether to adapt the network with
    test-time training (TTT) and how hard, trading depth error against compute. One step is one
    frame at 10 fps.

    ## Action Space

    ``Discrete(2 + len(ks))``; with the default ks = (1, 2, 4, 8, 16) that is ``Discrete(7)``:

    | action | meaning |
    |---|---|
    | 0 | skip: keep the current weights |
    | 1–5 | TTT-k on the current frame, k = 1, 2, 4, 8, 16 |
    | 6 | reset: restore the source weights |

    ``env.unwrapped.action_meanings`` names them. In ``scratch`` init every TTT starts from the
    source weights; in ``warm`` init it continues from the current weights.

    ## Observation Space

    ``Box(8,)`` float32, computed under the current weights on the frame about to be predicted:

    | index | name | range | meaning |
    |---|---|---|---|
    | 0 | entropy_mean_z | [-100, 100] | mean S-head entropy on masked pixels, z-scored (*) |
    | 1 | entropy_std_z | [-100, 100] | its spatial std, z-scored |
    | 2 | entropy_p90_z | [-100, 100] | its 90th percentile, z-scored |
    | 3 | entropy_quantile | [0, 1] | fraction of source frames with a lower mean entropy |
    | 4 | entropy_delta | [-200, 200] | change of entropy_mean_z since the previous frame |
    | 5 | frames_since_keyframe | [0, 1] | frames since the last TTT / 100, saturating (1 if none) |
    | 6 | current_k | [0, 1] | k of the TTT that produced the current weights / max k (0: source) |
    | 7 | adapted | {0, 1} | 1 when the current weights are not the source weights |

    (*) z = (x − mean) / max(std, 0.05 nats) over the checkpoint's calibration frames
    (held-out Clear streams).

    ## Rewards

    ``reward_t = −abs_rel_t − λ·cost_ms_t`` with λ = ``env.unwrapped.lam`` [1/ms] from the task
    spec. ``cost_ms = n_inference·ms_inference + k·ms_step(objective)`` from a device profile
    (deterministic); ``n_inference`` is 1, or 2 when the action changed the weights (the frame is
    predicted again). ``info["reward_vector"] = [−abs_rel, −cost_ms]`` for multi-objective use.
    The measured wall-clock of each step is ``env.unwrapped.last_wall_ms``; with
    ``cost="measured"`` (ids ``UT3StreamMeasured-<Task>-v0``, registered nondeterministic) it is
    also ``info["wall_ms"]`` and the charged cost. A measured-cost env always runs the network
    live: a table replays outcomes without the work whose wall-clock would be charged
    (``backend="table"`` is refused, saying so). ``UT3StreamMO-<Task>-v0``
    (:mod:`ut3_gym.envs.multi_objective`)
    returns the vector as the reward, with a ``reward_space``, for MO-Gymnasium. Deterministic
    ids keep ``info`` a pure function of (stream, actions), so Gymnasium's determinism check
    holds.
    A frame without valid ground truth gives no depth term (``info["valid"] = False``, its
    metrics NaN) — on recorded data (``kind = "folder"`` tasks) a frame may lack depth. There,
    ``info["intensity"]`` is ``None`` and ``info["kind"]`` ``unknown`` where the recording does
    not say.

    ## Starting State

    ``reset(seed=…)`` draws a stream from the task's seeds of ``split`` (``train`` by default)
    with ``self.np_random``, in epochs (each seed once, in a drawn order, before any repeats);
    ``reset(options={"stream_seed": s})`` plays ``make_stream(task, s)``
    for any s ≥ 0. Episodes start at frame 0 with the source weights. The train split is the
    task's first ``[train] streams`` train seeds (50) at ``[train] length`` frames (20), whose
    tables ship with the package: the default env steps on tables (``backend="auto"``) on a
    fresh install, and raises, naming the command that rebuilds it, where one is missing or
    stale (``backend="live"`` steps the same streams live instead). Val and test streams are
    100 frames.

    ## Episode End

    ``terminated`` after the last frame of the stream (20 frames on the train split, 100 on val
    and test); the final observation is all zeros. No truncation.

    ## Arguments

    | argument | type | default | meaning |
    |---|---|---|---|
    | ``task`` | name or ``TaskSpec`` | ``"Night"`` | the task (``envs/*.toml``) |
    | ``split`` | ``train``/``val``/``test`` | ``train`` | which seeds ``reset`` draws |
    | ``lam`` | float [1/ms], 0 … 1 | the task's | price of 1 ms of compute |
    | ``ttt_init`` | ``scratch``/``warm`` | the task's | TTT from the source or current weights |
    | ``objective`` | a registered objective | the task's | ``photo+mae``, ``mae``, ``photo`` |
    | ``length`` | int [frames], 2 … 10 000 | the split's | episode length (× px ≤ 2²⁹) |
    | ``cost`` | ``profile``/``measured`` | ``profile`` | modelled or measured cost |
    | ``profile`` | name or JSON path | the task's | the device cost profile |
    | ``backend`` | ``auto``/``live``/``table`` | ``auto`` | replay tables or run the network |
    | ``tables`` | folder | ``None`` | an extra table folder, searched first |
    | ``checkpoint`` | path | shipped | the source weights |
    | ``source`` | ``SourceModel`` | ``None`` | your own network (:mod:`ut3_gym.model.protocol`) |
    | ``ttt_config`` | ``TTTConfig`` | defaults | TTT settings |
    | ``render_mode`` | ``rgb_array`` | ``None`` | see *Rendering* |
    | ``threads`` | int, ≥ 1 | ``None`` | torch CPU threads (1 on a shared host) |
    | ``render_ttt`` | bool | ``False`` | re-run a keyframe's TTT to render adapted weights |

    Every argument is checked strictly, once, by the schema layer against this signature
    (:data:`ut3_gym._internal.schema.BOUNDS`), and combinations by
    :func:`~ut3_gym.envs.common.check_settings`; an unknown keyword or value raises naming the
    valid ones. Ids (:data:`~ut3_gym.envs.protocols.PROTOCOLS`), for every task:
    ``UT3Stream``, ``UT3StreamMeasured``, ``UT3StreamRT``, ``UT3StreamMO`` ``-<Task>-v0``.

    ## Rendering

    ``render()`` (``render_mode="rgb_array"``): see :class:`~ut3_gym.viz.env_render.Rendering`.

    >>> import gymnasium as gym
    >>> import ut3_gym
    >>> env = gym.make("UT3Stream-Night-v0", length=3, backend="live")
    >>> obs, info = env.reset(seed=0)
    >>> obs.shape, env.action_space
    ((8,), Discrete(7))
    >>> env.unwrapped.action_meanings[1], env.unwrapped.action_meanings[6]
    ('ttt-1', 'reset')
    >>> obs, reward, terminated, truncated, info = env.step(1)
    >>> bool(np.isclose(reward, -info["abs_rel"] - env.unwrapped.lam * info["cost_ms"]))
    True

    ## Version History

    - v0: initial release.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}  # noqa: RUF012 (Gymnasium API)
    obs_names: tuple[str, ...] = OBS_NAMES
    """The observation's fields, index → name."""
    trace_info: tuple[str, ...] = ()
    """``info`` keys a trace keeps besides the common ones (:func:`~ut3_gym.agents.rollout`)."""
    lam = LAM  # [1/ms] λ: checked whenever it is set (ut3_gym.envs.common.LAM)

    def __init__(
        self,
        task: str | TaskSpec = "Night",
        split: Literal["train", "val", "test"] = "train",
        lam: Annotated[float, Field(ge=0.0, le=BOUNDS["lam"].hi, allow_inf_nan=False)]
        | None = None,
        ttt_init: Literal["scratch", "warm"] | None = None,
        objective: Annotated[str, Field(min_length=1, max_length=64)] | None = None,
        length: Annotated[int, Field(ge=2, le=int(BOUNDS["length"].hi))] | None = None,
        cost: Literal["profile", "measured"] = "profile",
        profile: Annotated[str, Field(min_length=1, max_length=4096)] | None = None,
        backend: Literal["auto", "live", "table"] = "auto",
        tables: Annotated[str, Field(min_length=1, max_length=4096)] | None = None,
        checkpoint: Annotated[str, Field(min_length=1, max_length=4096)] | None = None,
        ttt_config: TTTConfig | None = None,
        render_mode: Literal["rgb_array"] | None = None,
        source: SourceModel | None = None,
        threads: Annotated[int, Field(ge=1, le=int(BOUNDS["threads"].hi))] | None = None,
        render_ttt: bool = False,
        **unknown: Any,
    ) -> None:
        refuse_unknown(unknown, self)
        # The schema layer checks every argument against the signature above (strict types,
        # the ranges of ut3_gym._internal.schema.BOUNDS): one line naming the field.
        check_source(source)  # the schema's check, with a hint
        given = {k: v for k, v in locals().items() if k not in ("self", "unknown", "__class__")}
        check_call(UT3StreamEnv.__init__, given, f"{type(self).__name__}({task_name(task)})")
        self.spec_task: TaskSpec = get_task(task)
        env = self.spec_task.env
        self.split = split
        self.seeds = split_seeds(self, split, given)
        self.lam = float(env.lam if lam is None else lam)
        self.init = ttt_init or env.init
        self.ttt_config = resolve_ttt(objective, ttt_config, env.objective)
        objective = self.ttt_config.objective
        self.objective = objective
        self.length = int(length or self.spec_task.split_length(split))
        self.cost = cost
        self.profile: DeviceProfile = load_profile(profile or env.profile)
        check_settings(
            self.spec_task, self.profile, objective, cost, backend, self.init, tables, self.length
        )
        self.backend_name, self.tables_dir = backend, None if tables is None else str(tables)
        check_source(source, checkpoint, self.spec_task)
        self.checkpoint = None if checkpoint is None else str(checkpoint)
        self.render_mode, self.render_ttt = render_mode, render_ttt
        self.threads = None if threads is None else int(threads)
        self.ks = tuple(env.ks)
        self.action_meanings = ("skip", *(f"ttt-{k}" for k in self.ks), "reset")
        self.action_space = spaces.Discrete(len(self.action_meanings))
        self._n_actions = len(self.action_meanings)
        lo = np.array([-Z_MAX] * 3 + [0.0, -2 * Z_MAX, 0.0, 0.0, 0.0], np.float32)
        hi = np.array([Z_MAX] * 3 + [1.0, 2 * Z_MAX, 1.0, 1.0, 1.0], np.float32)
        self.observation_space = spaces.Box(lo, hi, dtype=np.float32)
        self._source: SourceModel | None = source
        self._live: LiveBackend | None = None
        self._backend: Backend | None = None
        self._stream: Stream | LazyStream | None = None
        self._t = 0
        self._label: Label = None
        self._history: list[tuple[float, float, bool]] = []
        self._zcal: tuple | None = None
        self._epoch: list[int] = []  # indices into self.seeds still to visit this epoch
        self._keys: dict[int, TableKey] = {}  # table keys by stream seed
        self._found: dict[int, Path] = {}  # where each stream's table was found
        self._seen: tuple[int, Label, list[float]] | None = None  # see _values
        self._costs: dict[tuple[bool, bool, int], float] = {}  # step costs [ms] by case
        self._checked: dict[Path, Table] = {}  # tables checked for ground truth, by file
        self.last_wall_ms = 0.0
        """[ms] measured wall-clock of the last step (network work and bookkeeping)."""

    @property
    def config(self) -> EnvConfig:
        """The settings, resolved and checked once (:class:`~ut3_gym.envs.common.EnvConfig`)."""
        return EnvConfig.of(self)

    def _apply_threads(self) -> None:
        apply_threads(self.threads)

    # -- Gymnasium API -------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=reset_seed(seed))
        check_id_task(self)  # gym.make(id, task=…) would score another task under the id
        self._apply_threads()
        if options is not None and not isinstance(options, Mapping):
            raise TypeError(
                f"options must be a mapping such as {{'stream_seed': 3}}, got {options!r}"
            )
        options = dict(options or {})
        if isinstance(options.get("stream_seed"), np.integer):  # numpy's integers are integers
            options["stream_seed"] = int(options["stream_seed"])
        opts = validate(ResetOptions, options, f"{type(self).__name__}.reset options")
        if opts.stream_seed is not None:
            stream_seed = opts.stream_seed
        else:
            if not self.seeds:
                raise ValueError(
                    f"task {self.spec_task.name!r} has no {self.split!r} streams; pass "
                    "options={'stream_seed': s} or another split"
                )
            # Epochs: every seed of the split once, in an order drawn from ``np_random``, before
            # any repeats (60 resets visit ≥ 50 distinct streams of a 50-stream split; uniform
            # draws would visit ≈ 35). A new seed starts a new epoch.
            if seed is not None or not self._epoch:
                self._epoch = [int(i) for i in self.np_random.permutation(len(self.seeds))]
            stream_seed = int(self.seeds[self._epoch.pop()])
        self._backend = self._choose_backend(stream_seed)
        if self.spec_task.kind != "folder" and not isinstance(self._backend, LiveBackend):
            # A replay looks every answer up: the pixels are rendered only if render() asks.
            self._stream = LazyStream(self.spec_task, stream_seed, self.length)
        else:
            self._stream = make_stream(self.spec_task, stream_seed, self.length)
        self._T = len(self._stream)
        # Recorded frames of unknown conditions have NaN intensity; info reports None for them
        # (Gymnasium's determinism check compares info values, and NaN ≠ NaN).
        self._intensity = [v if v == v else None for v in self._stream.intensity.tolist()]
        self._backend.begin(self._stream)
        self._seen = None
        self._t = 0
        self._label = None
        self._since = SINCE_CAP
        self._k = 0
        self._prev_z = None
        self._history = []
        obs = self._observe(None, 0)
        return obs, {
            "frame": 0,
            "stream_seed": stream_seed,
            "intensity": self._intensity[0],
        }

    def _observe(self, label: Label, t: int, extra: tuple[float, ...] = ()) -> np.ndarray:
        # Plain Python floats: a table-backend step must cost microseconds.
        s0, s1, s2 = self._values(label, t)[7:]
        if self._zcal is None:
            cal = self.source.calibration
            self._zcal = (*cal.mean.tolist(), *cal.scale.tolist(), cal.sorted_mean.tolist())
        m0, m1, m2, c0, c1, c2, sorted_mean = self._zcal
        z0 = min(max((s0 - m0) / c0, -Z_MAX), Z_MAX)
        z1 = min(max((s1 - m1) / c1, -Z_MAX), Z_MAX)
        z2 = min(max((s2 - m2) / c2, -Z_MAX), Z_MAX)
        delta = 0.0 if self._prev_z is None else z0 - self._prev_z
        self._prev_z = z0
        quantile = bisect.bisect_right(sorted_mean, s0) / len(sorted_mean)
        since = min(self._since, SINCE_CAP) / SINCE_CAP
        adapted = 0.0 if label is None else 1.0
        return np.array(
            [z0, z1, z2, quantile, delta, since, self._k / self.ks[-1], adapted, *extra],
            dtype=np.float32,
        )

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        check_can_step(self)
        assert self._backend is not None and self._stream is not None  # checked above
        T = self._T
        a = action_index(action, self._n_actions)
        self._apply_threads()
        t0 = time.perf_counter()
        backend, t, label = self._backend, self._t, self._label
        k = 0
        if a == 0:
            new = label
        elif a == self._n_actions - 1:
            new = None
        else:
            k = self.ks[a - 1]
            new = backend.adapt(label, t, k)
        changed = new != label or k > 0
        values = self._values(new, t)
        wall_ms = backend.take_wall_ms()
        if self.cost == "profile":
            cost_key = (t == 0, changed, k)
            cost_ms = self._costs.get(cost_key)
            if cost_ms is None:
                cost_ms = self.profile.step_cost_ms(self.objective, t, changed, k)
                self._costs[cost_key] = cost_ms
        else:
            cost_ms = wall_ms
        m = values[:7]
        valid = m[0] == m[0]  # NaN when the frame has no valid ground truth
        abs_rel = m[0] if valid else 0.0
        reward = -abs_rel - self.lam * cost_ms
        if k:
            self._since, self._k = 0, k
        else:
            self._since += 1
            if new is None:
                self._k = 0
        self._label = new
        self._t = t + 1
        terminated = self._t >= T
        intensity = self._intensity[t]
        obs = np.zeros(len(OBS_NAMES), np.float32) if terminated else self._observe(new, self._t)
        self._history.append((float(self._stream.intensity[t]), values[7], k > 0))
        info: dict[str, Any] = dict(zip(METRIC_NAMES, m, strict=True))
        self.last_wall_ms = wall_ms + (time.perf_counter() - t0) * 1000.0
        if self.cost == "measured":
            info["wall_ms"] = wall_ms  # the network time of this frame, which is charged
        info.update(
            cost_ms=cost_ms,
            reward_vector=np.array([-abs_rel, -cost_ms]),
            k=k,
            keyframe=k > 0,
            valid=valid,
            intensity=intensity,
            kind=self._stream.kind[t],
            frame=t,
            stream_seed=self._stream.seed,
        )
        return obs, float(reward), terminated, False, info

    def close(self) -> None:
        self._backend = None
        self._live = None
