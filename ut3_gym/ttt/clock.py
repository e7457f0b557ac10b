"""The streaming clock: when each job runs, which frame it takes, which frames each output scores.

Time runs on an integer grid so that the env and the oracle agree exactly (no float ties at a
deadline) and the oracle's time axis stays small: one tick is :data:`TICK_MS` of the *profile's*
device, i.e. ``TICK_MS / speed`` ms of wall-clock on a device ``speed`` times faster. A pass and
a TTT step each cost their profile time rounded to whole ticks (at least one): at the reference
profile 10 ms and 30 ms instead of 9.535 and 29.518. Δ is rounded to the grid too.

Frames arrive every Δ = 1000/fps ms (frame i at i·Δ); frame i's deadline is (i + 1)·Δ. The
device runs one job at a time:

1. When it is free at time τ it takes the newest arrived frame it has not processed, f (frames
   that arrived while it was busy and are no longer newest are *dropped*); with none it idles
   until the next arrival.
2. The job starts at s with an inference pass under the current weights; its depth of f is
   published at p = s + c_inf (an anytime output) and the observation is computed from it.
3. The action: skip ends the job at p; TTT-k adapts on f and runs a second pass, publishing the
   adapted depth of f at E = p + (k steps + a pass); reset restores the source weights and runs a
   pass (E = p + a pass; at the source weights reset is skip).

Frame i is scored once, at its deadline, with the latest output published at or before it.
One decision's *window* runs from its first output p to the next decision's first output p'
(or to the end of the stream): every frame whose deadline falls in [p, p') is scored with an
output of this job, which is why a step's reward is a function of the decisions made so far.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated, NamedTuple

from pydantic import Field

from ut3_gym._internal.arguments import checked
from ut3_gym._internal.schema import BOUNDS, Ks, whole
from ut3_gym.ttt.cost import DeviceProfile

TICK_MS = 1.0
"""[ms of the profile's device] the clock's grid: a pass and a TTT step each cost a whole number
of ticks (at least one); a tick is ``TICK_MS / speed`` ms of wall-clock."""
DEFAULT_FPS = 10.0
"""[Hz] the frame rate of every shipped task's streams."""
LAG_MAX = 8
"""[frames] the largest lag a table holds: an output of frame f is scored on frames f … f + 8.
At the reference profile, 10 fps and speed 1 the slowest action (TTT-16, 489 ms) reaches a lag
of 4; settings that could reach more than 8 are refused by :meth:`Clock.check_lag`."""


def ticks(ms: float) -> int:
    """Whole ticks of ``ms`` [ms] (rounded, at least one)."""
    return max(1, round(ms / TICK_MS))


class Segment(NamedTuple):
    """Frames ``first … last`` (inclusive; empty when last < first) scored with one output."""

    first: int
    last: int


@dataclass(frozen=True)
class Clock:
    """The timing of one streaming episode on a device profile.

    ``inference`` and ``extra`` are in ticks: ``extra[t][a]`` is what action ``a`` adds to a job
    on frame t after its first pass (0 for skip).
    """

    n_frames: int
    """T, frames in the stream."""
    tick_ms: float
    """[ms] wall-clock of one tick (``TICK_MS / speed``)."""
    frame: int
    """Δ [ticks] between arrivals."""
    inference: tuple[int, ...]
    """[T] first-pass ticks of a job on frame t."""
    extra: tuple[tuple[int, ...], ...]
    """[T][n_actions] ticks after the first pass."""

    def __post_init__(self) -> None:
        """Refuse a clock built in code whose parts disagree (a ``ValueError`` naming the
        part): T frames ≥ 1, one first pass and one row of action costs per frame, whole
        ticks ≥ 1 (a skip adds 0), the same actions on every frame."""
        n = self.n_frames
        problem = (
            f"n_frames = {n!r}: a whole number ≥ 1"
            if not (whole(n) and n >= 1)
            else f"frame = {self.frame!r}: a whole number of ticks ≥ 1"
            if not (whole(self.frame) and self.frame >= 1)
            else f"tick_ms = {self.tick_ms!r}: finite and > 0"
            if not (isinstance(self.tick_ms, float | int) and 0 < self.tick_ms < math.inf)
            else f"inference holds {len(self.inference)} first passes for {n} frames"
            if len(self.inference) != n
            else f"extra holds {len(self.extra)} rows for {n} frames"
            if len(self.extra) != n
            else "inference: every first pass is a whole number of ticks ≥ 1"
            if not all(whole(c) and c >= 1 for c in self.inference)
            else "extra: every row is (0 for skip, then whole ticks ≥ 1), all of one length ≥ 2"
            if not all(
                len(row) == len(self.extra[0]) >= 2
                and row[0] == 0
                and all(whole(c) and c >= 1 for c in row[1:])
                for row in self.extra
            )
            else ""
        )
        if problem:
            raise ValueError(f"Clock: {problem}")

    @classmethod
    @checked
    def from_profile(
        cls,
        profile: DeviceProfile,
        objective: str,
        ks: Ks,
        n_frames: Annotated[int, Field(ge=2, le=int(BOUNDS["length"].hi))],
        fps: Annotated[float, Field(ge=BOUNDS["fps"].lo, le=BOUNDS["fps"].hi)] = DEFAULT_FPS,
        speed: Annotated[float, Field(ge=BOUNDS["speed"].lo, le=BOUNDS["speed"].hi)] = 1.0,
        check_lag: bool = True,
    ) -> Clock:
        """The clock of a ``speed``-times faster device than ``profile`` at ``fps`` [Hz].

        Actions are indexed as in the env: 0 skip, 1..|K| TTT-ks[a−1], |K|+1 reset.
        ``check_lag``: refuse settings whose outputs could be scored past the tables' lags
        (:meth:`check_lag`; a clock that scores every frame at lag 0 checks only that a pass
        fits a frame interval).
        """
        inference, extra = [], []
        for t in range(n_frames):
            first = profile.step_cost_ms(objective, t, False, 0)
            step = profile.step_cost_ms(objective, t, False, 1) - first
            c_pass, c_step = ticks(first), ticks(step)
            inference.append(c_pass)
            extra.append((0, *(k * c_step + c_pass for k in ks), c_pass))
        clock = cls(
            n_frames=n_frames,
            tick_ms=TICK_MS / speed,
            frame=ticks(1000.0 / fps * speed),
            inference=tuple(inference),
            extra=tuple(extra),
        )
        clock.check_lag(LAG_MAX if check_lag else 1 << 30)
        return clock

    @property
    def end(self) -> int:
        """[ticks] the last deadline, T·Δ: the episode is over once it has passed."""
        return self.n_frames * self.frame

    def max_lag(self) -> int:
        """[frames] the largest lag any schedule can reach on this clock."""
        worst = max(self.inference) + max(
            c0 + max(ex) for c0, ex in zip(self.inference, self.extra, strict=True)
        )
        # A job starts less than Δ after its frame's arrival; its output of f serves until the
        # next job's first pass, so the last frame scored with it has (i + 1)·Δ < (f + 1)·Δ + worst.
        return math.ceil(worst / self.frame) - 1

    def check_lag(self, lag_max: int = LAG_MAX) -> None:
        """Refuse a clock whose outputs could be scored more than ``lag_max`` frames on.

        Raises:
            ValueError: naming the lag needed and the limit.
        """
        if self.inference[0] >= self.frame:
            raise ValueError(
                f"one inference pass ({self.inference[0] * self.tick_ms:g} ms) does not fit in "
                f"a frame interval ({self.frame * self.tick_ms:g} ms; both on the clock's grid "
                f"of {self.tick_ms:g} ms ticks, rounded to whole ticks): frame 0 would have no "
                "depth; raise speed or lower fps"
            )
        need = self.max_lag()
        if need > lag_max:
            raise ValueError(
                f"this setting can score an output {need} frames after its frame, but tables "
                f"hold lags up to {lag_max}; raise speed or lower fps"
            )

    def next_job(self, free: int, f: int) -> tuple[int, int] | None:
        """The job after one on frame ``f`` that freed the device at ``free`` [ticks]:
        (frame, start tick), or None when the episode is over (f was the last frame, or every
        deadline has passed); a ``ValueError`` for a frame or tick the clock lacks."""
        if not (whole(f) and 0 <= f < self.n_frames and whole(free) and free >= 0):
            raise ValueError(f"next_job: free = {free!r}, f = {f!r}; valid: a tick ≥ 0 and a frame")
        if f + 1 >= self.n_frames or free >= self.end:
            return None
        newest = min(free // self.frame, self.n_frames - 1)
        if newest > f:
            return newest, free
        return f + 1, (f + 1) * self.frame

    def scored(self, lo: int, hi: int) -> Segment:
        """Frames whose deadline (i + 1)·Δ lies in [lo, hi) [ticks]."""
        first = max(0, -(-lo // self.frame) - 1)
        last = min(self.n_frames - 1, -(-hi // self.frame) - 2)
        return Segment(first, last)


class Job(NamedTuple):
    """One decision's timing: its outputs and the frames each scores."""

    published: int
    """[ticks] when the first pass's output of f is published (the decision time)."""
    end: int
    """[ticks] when the device is free again (the second output, if any, is published)."""
    before: Segment
    """Frames scored with the first output (under the weights held before the action)."""
    after: Segment
    """Frames scored with the job's final output (empty for skip: ``before`` covers them)."""
    next: tuple[int, int] | None
    """The next job's (frame, start tick), or None at the end of the episode."""


def plan_job(clock: Clock, f: int, start: int, action: int) -> Job:
    """Timing of the job on frame ``f`` started at ``start`` [ticks] with ``action``
    (a ``ValueError`` for a frame, start or action the clock does not have)."""
    if not (whole(f) and 0 <= f < clock.n_frames):
        raise ValueError(f"plan_job: f = {f!r}; valid: a frame 0 … {clock.n_frames - 1}")
    if not (whole(start) and 0 <= start <= clock.end):
        raise ValueError(f"plan_job: start = {start!r}; valid: a tick 0 … {clock.end}")
    if not (whole(action) and 0 <= action < len(clock.extra[f])):
        raise ValueError(f"plan_job: action = {action!r}; valid: 0 … {len(clock.extra[f]) - 1}")
    published = start + clock.inference[f]
    end = published + clock.extra[f][action]
    nxt = clock.next_job(end, f)
    horizon = clock.end + 1 if nxt is None else nxt[1] + clock.inference[nxt[0]]
    if end == published:
        return Job(published, end, clock.scored(published, horizon), Segment(0, -1), nxt)
    return Job(published, end, clock.scored(published, end), clock.scored(end, horizon), nxt)
