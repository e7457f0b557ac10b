"""The streaming environment: a real clock, stale depth, no λ (``UT3StreamRT-<Task>-v0``)."""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
from gymnasium import spaces
from pydantic import Field

from ut3_gym._internal.schema import BOUNDS, check_call
from ut3_gym.envs.common import CLOCK, OBS_NAMES, SINCE_CAP, action_index, check_can_step
from ut3_gym.envs.lam import UT3StreamEnv
from ut3_gym.ttt.clock import DEFAULT_FPS, LAG_MAX, Clock, Job, plan_job

RT_OBS_NAMES = (*OBS_NAMES, "output_lag", "frames_dropped")
"""Observation layout of the streaming env: the λ env's eight fields, then two."""

Fps = Annotated[float, Field(ge=BOUNDS["fps"].lo, le=BOUNDS["fps"].hi, allow_inf_nan=False)]
"""[frames/s] The stream's frame rate."""
Speed = Annotated[float, Field(ge=BOUNDS["speed"].lo, le=BOUNDS["speed"].hi, allow_inf_nan=False)]
"""[×] How much slower the device runs than its profile."""


class UT3StreamRTEnv(UT3StreamEnv):
    """
    ## Description

    The streaming protocol. Frames arrive every Δ = 1000/fps ms while the device works; the
    planner always uses the *latest published* depth map, which is stale by the frames that
    arrived since. Compute is paid in staleness, not with a λ: a slow TTT lets the depth of
    an old frame stand in for the new ones, and frames that arrive while the device is busy and
    are no longer newest are never processed (dropped). One step is one decision, on the newest
    frame the device has taken.

    ## Semantics (exact, on the clock's 1 ms grid)

    - Frame i arrives at i·Δ; its deadline is (i + 1)·Δ. Costs are the device profile's
      divided by ``speed`` (a device ``speed`` times faster), each rounded to whole 1 ms ticks.
    - When the device is free it takes the newest arrived frame it has not processed, f (it
      idles until the next arrival if there is none), and runs the inference pass under the
      current weights. Its depth of f is published as soon as the pass ends (an anytime output)
      and the observation is computed from it; then the agent acts:
      skip (the job ends), TTT-k (adapt on f, then a second pass publishes the adapted depth of
      f), reset (the source weights, then a pass; at the source weights reset is skip).
    - Frame i is scored once, at its deadline, with the latest published depth — of some frame
      f' ≤ i, against the ground truth of frame i (lag i − f' frames).

    ## Action Space

    As :class:`~ut3_gym.envs.lam.UT3StreamEnv`: ``Discrete(7)``, 0 skip, 1–5 TTT-k with
    k ∈ (1, 2, 4, 8, 16), 6 reset.

    ## Observation Space

    ``Box(10,)`` float32: the λ env's eight fields for the decision frame f (under the weights
    held when it was taken; ``frames_since_keyframe`` counts stream frames, not decisions), then

    | index | name | range | meaning |
    |---|---|---|---|
    | 8 | output_lag | [0, 8] | frames that arrived after f by the time its first output is out |
    | 9 | frames_dropped | [0, T] | frames dropped (never processed) since the previous decision |

    A scheduler trained on the λ env's eight fields reads the prefix.

    ## Rewards

    ``reward = −Σ abs_rel(i) − lam·cost_ms`` over the frames i whose deadline falls between this
    decision's first output and the next decision's first output (or the stream's end): exactly
    the frames scored with this job's outputs. ``lam`` [1/ms] is an optional price of device
    time, 0 by default (no λ). ``info`` holds ``scored`` (those frames), ``lags`` (i − f for
    each), ``scored_abs_rel`` and ``scored_a1`` (each one's; NaN without ground truth), ``dropped``
    (frames skipped over before the next decision), ``cost_ms`` (the job's
    device time), ``abs_rel`` / ``a1`` (means over the scored frames, NaN if none) and the sums
    ``abs_rel_sum``, ``a1_sum``, ``lag_sum``, ``n_scored`` for exact episode means.

    ## Episode End

    ``terminated`` when the last frame has been scored (the job on the last frame has ended,
    or the device came free after the last deadline).

    ## Arguments

    Those of :class:`~ut3_gym.envs.lam.UT3StreamEnv` (``lam`` defaults to 0 here, ``cost`` must be
    ``profile``), plus ``fps`` [Hz] (default 10, the streams' rate) and ``speed`` (default 1).
    Settings whose slowest job could score an output more than 8 frames later (the lags a table
    holds) are refused.

    >>> import gymnasium as gym
    >>> import ut3_gym
    >>> env = gym.make("ut3_gym:UT3StreamRT-Night-v0", split="test", backend="table")
    >>> obs, info = env.reset(options={"stream_seed": 1})
    >>> obs.shape
    (10,)
    >>> obs, reward, terminated, truncated, info = env.step(5)  # TTT-16 at speed 1
    >>> info["scored"], info["lags"], info["dropped"]  # frames 0, 1 served by the old depth
    ([0, 1], [0, 1], 1)

    ## Version History

    - v0: initial release.
    """

    obs_names = RT_OBS_NAMES
    clock = CLOCK  # checked whenever it is set (ut3_gym.envs.common.CLOCK)
    trace_info: tuple[str, ...] = (
        "n_scored", "abs_rel_sum", "a1_sum", "lag_sum", "dropped", "published_ms", "end_ms",
    )  # fmt: skip

    def __init__(
        self,
        task: Any = "Night",
        *,
        fps: Fps = DEFAULT_FPS,
        speed: Speed = 1.0,
        lam: float | None = None,
        cost: str = "profile",
        **kwargs: Any,
    ) -> None:
        if cost != "profile":
            raise ValueError(
                f"the streaming clock runs on a device profile; cost={cost!r} is not supported "
                "(valid: 'profile'; pass profile=PATH for your device's costs)"
            )
        # fps and speed through the schema layer (the rest is the λ env's own check).
        mine = {"task": task, "fps": fps, "speed": speed, "lam": lam, "cost": cost}
        check_call(UT3StreamRTEnv.__init__, mine, f"{type(self).__name__}({task})")
        super().__init__(task, lam=0.0 if lam is None else lam, cost=cost, **kwargs)  # type: ignore[arg-type]
        self.fps = float(fps)
        self.speed = float(speed)
        self.metadata = {**self.metadata, "render_fps": self.fps}
        # Built once for the default length, to refuse a setting before any episode runs.
        self.clock = self._make_clock(self.length)
        self._jobs: dict[tuple[int, int, int], Job] = {}  # plan_job's answers on this clock
        base = self.observation_space
        assert isinstance(base, spaces.Box)
        lo = np.concatenate([base.low, np.zeros(2, np.float32)])
        hi = np.concatenate([base.high, np.array([LAG_MAX, 10_000], np.float32)])
        self.observation_space = spaces.Box(lo, hi, dtype=np.float32)

    def _make_clock(self, n_frames: int) -> Clock:
        return Clock.from_profile(
            self.profile, self.objective, self.ks, n_frames, fps=self.fps, speed=self.speed
        )

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = super().reset(seed=seed, options=options)
        if self.clock.n_frames != self._T:
            self.clock = self._make_clock(self._T)
            self._jobs = {}
        self._f, self._start = 0, 0
        self._keyframe: int | None = None
        lag = self._lag(0, 0)
        info.update(lag=lag, dropped=0)
        return self._rt_obs(obs, lag, 0), info

    def _lag(self, f: int, start: int) -> int:
        published = start + self.clock.inference[f]
        return min(published // self.clock.frame, self._T - 1) - f

    @staticmethod
    def _rt_obs(obs: np.ndarray, lag: int, dropped: int) -> np.ndarray:
        return np.concatenate([obs, np.array([lag, dropped], np.float32)])

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        check_can_step(self)
        assert self._backend is not None and self._stream is not None  # checked above
        a = action_index(action, self._n_actions)
        self._apply_threads()
        backend, f, start, held = self._backend, self._f, self._start, self._label
        # The held weights' output of f first: a live backend keeps one adapted state only.
        held_errs = backend.lagged(held, f)  # [LAG_MAX + 1, 2]
        held_entropy = self._values(held, f)[7]
        reset_action = self._n_actions - 1
        k = 0
        if a == 0 or (a == reset_action and held is None):
            a, new = 0, held  # at the source weights reset is skip
        elif a == reset_action:
            new = None
        else:
            k = self.ks[a - 1]
            new = backend.adapt(held, f, k)
        job = self._jobs.get((f, start, a))
        if job is None:  # a pure function of the clock and its arguments
            job = self._jobs[f, start, a] = plan_job(self.clock, f, start, a)
        scored: list[int] = []
        lags: list[int] = []
        errors: list[float] = []
        a1s: list[float] = []
        abs_rel_sum = a1_sum = 0.0  # frames without ground truth (NaN) add nothing
        for seg, label in ((job.before, held), (job.after, new)):
            if seg.last < seg.first:
                continue
            errs = (held_errs if label == held else backend.lagged(label, f)).tolist()
            for i in range(seg.first, seg.last + 1):
                e, a1 = errs[i - f]
                scored.append(i)
                lags.append(i - f)
                errors.append(e)
                a1s.append(a1)
                abs_rel_sum += e if e == e else 0.0
                a1_sum += a1 if a1 == a1 else 0.0
        backend.take_wall_ms()
        cost_ms = (job.end - start) * self.clock.tick_ms
        reward = -abs_rel_sum - self.lam * cost_ms
        if k:
            self._keyframe, self._k = f, k
        elif new is None:
            self._k = 0
        self._label = new
        stream = self._stream
        self._history.append((float(stream.intensity[f]), held_entropy, k > 0))
        n = len(scored)
        info: dict[str, Any] = {
            "frame": f,
            "k": k,
            "keyframe": k > 0,
            "scored": scored,
            "lags": lags,
            "scored_abs_rel": errors,
            "scored_a1": a1s,
            "n_scored": n,
            "abs_rel_sum": abs_rel_sum,
            "a1_sum": a1_sum,
            "lag_sum": int(sum(lags)),
            "abs_rel": abs_rel_sum / n if n else float("nan"),
            "a1": a1_sum / n if n else float("nan"),
            "cost_ms": cost_ms,
            "published_ms": job.published * self.clock.tick_ms,
            "end_ms": job.end * self.clock.tick_ms,
            "reward_vector": np.array([-abs_rel_sum, -cost_ms]),
            "intensity": self._intensity[f],
            "kind": stream.kind[f],
            "stream_seed": stream.seed,
        }
        if job.next is None:
            info["dropped"] = self._T - 1 - f
            self._t = self._T
            obs = np.zeros(len(RT_OBS_NAMES), np.float32)
            return obs, reward, True, False, info
        f2, start2 = job.next
        info["dropped"] = f2 - f - 1
        self._f, self._start, self._t = f2, start2, f + 1  # render() shows frame f
        self._since = f2 - self._keyframe if self._keyframe is not None else SINCE_CAP
        lag = self._lag(f2, start2)
        obs = self._observe(new, f2, (lag, f2 - f - 1))
        return obs, reward, False, False, info

    def optimal_actions(self) -> np.ndarray:
        """[n_decisions] the streaming oracle's actions for the current episode (its table)."""
        from ut3_gym.replay.streaming_oracle import solve_streaming

        return solve_streaming(self.table(), self.clock, self.lam).actions
