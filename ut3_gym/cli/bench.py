"""Benchmarks that print a figure with its ratio to a reference workload timed in the same run.

A ratio to a fixed reference makes figures comparable across machines and across runs on a busy
machine; absolute milliseconds are printed too. Timings are never asserted in unit tests.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Timing:
    """A timed figure and its reference."""

    name: str
    ms: float
    """[ms] per unit of work (median over repeats)."""
    reference_ms: float
    """[ms] the reference workload, timed in the same run."""

    @property
    def ratio(self) -> float:
        return self.ms / self.reference_ms

    def line(self, unit: str) -> str:
        return (
            f"{self.name}: {self.ms:.2f} ms/{unit}  (reference {self.reference_ms:.2f} ms, "
            f"ratio {self.ratio:.2f})"
        )


def time_ms(fn: Callable[[], object], repeats: int = 5, number: int = 1) -> float:
    """Median wall-clock [ms] of ``number`` calls of ``fn``, per call, over ``repeats`` runs."""
    fn()  # warm-up
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        runs.append((time.perf_counter() - t0) * 1000.0 / number)
    return float(np.median(runs))


@contextlib.contextmanager
def one_thread() -> Iterator[None]:
    """BLAS/OpenMP thread pools (threadpoolctl) and torch's intra-op threads limited to one for
    the duration; restored after."""
    import torch
    from threadpoolctl import threadpool_limits

    before = torch.get_num_threads()
    try:
        with threadpool_limits(limits=1):
            torch.set_num_threads(1)
            yield
    finally:
        torch.set_num_threads(before)


def reference_numpy_ms(repeats: int = 5) -> float:
    """[ms] A fixed numpy workload: a 256×256 float32 matmul chain plus elementwise math, on one
    thread (:func:`one_thread`), so its time, and every ratio to it, does not depend on how many
    BLAS threads the host gives numpy."""
    rng = np.random.default_rng(0)
    a = rng.standard_normal((256, 256), dtype=np.float32)
    x = rng.standard_normal((64, 224, 8), dtype=np.float32)

    def work() -> None:
        b = a
        for _ in range(4):
            b = np.tanh(b @ a * 0.01)
        np.exp(-np.abs(x)).sum()
        np.argmin(x, axis=2)

    with one_thread():
        return time_ms(work, repeats=repeats, number=5)


def bench_world(task: str = "Night", frames: int = 40, seed: int = 0) -> Timing:
    """[ms] per generated frame at the task's resolution, cache off (render + shift + encode)."""
    from ut3_gym.world.stream import make_stream

    ref = reference_numpy_ms()
    make_stream(task, seed, length=4, use_cache=False)  # warm-up (renderer constants)
    t0 = time.perf_counter()
    make_stream(task, seed, length=frames, use_cache=False)
    ms = (time.perf_counter() - t0) * 1000.0 / frames
    return Timing(name=f"world ({task}, {frames} frames)", ms=ms, reference_ms=ref)


def _steps_per_s(env, actions: np.ndarray, seconds: float = 2.0) -> float:
    """Raw ``env.step`` throughput with precomputed actions, resetting at episode ends."""
    env.reset(seed=0)
    n, i, t0 = 0, 0, time.perf_counter()
    deadline = t0 + seconds
    while True:
        for _ in range(1000):
            _, _, term, trunc, _ = env.step(actions[i])
            i = (i + 1) % len(actions)
            if term or trunc:
                env.reset()
        n += 1000
        if time.perf_counter() > deadline:
            break
    return n / (time.perf_counter() - t0)


def bench_env_table(task: str = "Night", stream_seed: int | None = None) -> tuple[float, float]:
    """Steps/s of the table-backend env (unwrapped, one core) and of CartPole-v1 stepped the
    same way in the same run."""
    import gymnasium as gym
    import torch

    from ut3_gym.envs.registration import env_id

    torch.set_num_threads(1)
    spec_seed = stream_seed if stream_seed is not None else _first_test_seed(task)
    env: Any = gym.make(env_id(task), split="test", backend="table").unwrapped
    env.reset(options={"stream_seed": spec_seed})
    seeds = [spec_seed]
    env.seeds = tuple(seeds)  # every reset replays the tabulated stream
    rng = np.random.default_rng(0)
    ours = _steps_per_s(env, rng.integers(0, env.action_space.n, 4096))
    cart: Any = gym.make("CartPole-v1").unwrapped
    ref = _steps_per_s(cart, rng.integers(0, 2, 4096))
    return ours, ref


def _first_test_seed(task: str) -> int:
    from ut3_gym.tasks import get_task

    return get_task(task).seeds.test[0]


def bench_env_live(task: str = "Night", length: int = 20, threads: int = 2) -> tuple[float, float]:
    """[ms] per live env step, and [ms] per step of the same network operations called directly
    (TTT engine and inference) in the same run."""
    import gymnasium as gym
    import torch

    from ut3_gym.envs.registration import env_id
    from ut3_gym.ttt.engine import TTTEngine
    from ut3_gym.ttt.frames import frame_from_stream
    from ut3_gym.world.stream import make_stream

    torch.set_num_threads(threads)
    seed = _first_test_seed(task)
    actions = [(0, 1, 0, 3, 0, 0, 5, 0, 6, 2)[t % 10] for t in range(length)]
    env: Any = gym.make(env_id(task), length=length, backend="live").unwrapped
    stream = make_stream(task, seed, length)

    def run_env() -> None:
        env.reset(options={"stream_seed": seed})
        for a in actions:
            env.step(a)

    engine = TTTEngine(env.source)
    ks = env.ks

    def run_raw() -> None:
        state = engine.source_state
        engine.load(state)
        engine.infer(stream.rgb[0:1], seed, [0])
        for t, a in enumerate(actions):
            if 1 <= a <= len(ks):
                state = engine.adapt(frame_from_stream(stream, t), ks[a - 1]).state
                engine.infer(stream.rgb[t : t + 1], seed, [t])
            elif a == len(ks) + 1:
                state = engine.source_state
                engine.load(state)
                engine.infer(stream.rgb[t : t + 1], seed, [t])
            if t + 1 < length:
                engine.infer(stream.rgb[t + 1 : t + 2], seed, [t + 1])

    env_ms = time_ms(run_env, repeats=3) / length
    raw_ms = time_ms(run_raw, repeats=3) / length
    return env_ms, raw_ms


def bench_oracle(task: str = "Night") -> tuple[float, float]:
    """[ms] to solve the oracle on one shipped test table, and the numpy reference."""
    from ut3_gym._internal.paths import SHIPPED_TABLES
    from ut3_gym.model.checkpoint import source_model
    from ut3_gym.replay import oracle
    from ut3_gym.replay.tables import load_table, table_key
    from ut3_gym.replay.tabulate import tabulated_ttt
    from ut3_gym.tasks import get_task
    from ut3_gym.ttt.cost import load_profile

    spec = get_task(task)
    key = table_key(spec, spec.seeds.test[0], spec.length, source_model(), tabulated_ttt(spec))
    table = load_table(SHIPPED_TABLES / key.filename())
    profile = load_profile(spec.env.profile)
    ms = time_ms(lambda: oracle.solve(table, spec.env.lam, profile, spec.env.objective), repeats=5)
    return ms, reference_numpy_ms()


def bench_streaming(
    task: str = "Night", speeds: tuple[float, ...] = (1.0, 4.0)
) -> dict[str, float]:
    """[ms] the streaming oracle per shipped 100-frame test stream at each speed, its decision
    points, and the λ oracle on the same table (the same-run reference)."""
    import functools

    import gymnasium as gym

    from ut3_gym.envs.registration import rt_env_id
    from ut3_gym.replay import oracle
    from ut3_gym.replay.streaming_oracle import solve_streaming
    from ut3_gym.tasks import get_task

    spec = get_task(task)
    out: dict[str, float] = {}
    for speed in speeds:
        env: Any = gym.make(rt_env_id(task), split="test", backend="table", speed=speed).unwrapped
        env.reset(options={"stream_seed": spec.seeds.test[0]})
        solve = functools.partial(solve_streaming, env.table(), env.clock)
        out[f"streaming x{speed:g}"] = time_ms(solve, repeats=3)
        out[f"states x{speed:g}"] = float(solve().n_states)
        if "lambda" not in out:  # the same table at every speed: one reference
            reference = functools.partial(
                oracle.solve, env.table(), spec.env.lam, env.profile, env.objective
            )
            out["lambda"] = time_ms(reference, repeats=3)
    return out


def bench_ttt(task: str = "Night", repeats: int = 15, threads: int = 2) -> dict[str, float]:
    """[ms] per TTT step of each objective and per inference pass, torch threads fixed; the
    photometric objectives also with the depth-independent terms recomputed every step (the
    reference, same run; :func:`ut3_gym.ttt.cost.interleaved_ms`). Medians."""
    import torch

    from ut3_gym.model.checkpoint import source_model
    from ut3_gym.ttt.cost import interleaved_ms
    from ut3_gym.ttt.engine import TTTConfig, TTTEngine
    from ut3_gym.ttt.objectives import OBJECTIVES
    from ut3_gym.world.stream import make_stream

    torch.set_num_threads(threads)
    source = source_model()
    stream = make_stream(task, _first_test_seed(task), length=3)
    engines = {}
    for objective in OBJECTIVES:
        engines[objective] = TTTEngine(source, TTTConfig(objective=objective))
        if OBJECTIVES[objective].uses("photo"):
            reference = TTTEngine(source, TTTConfig(objective=objective))
            reference.precompute = False
            engines[f"{objective} (per-step terms)"] = reference
    return interleaved_ms(engines, stream, 2, repeats)


def bench_tabulate(
    task: str = "Night", length: int = 100, seed: int | None = None, threads: int = 1
) -> dict[str, Any]:
    """One exact table of ``length`` frames, timed, and its floor: the same inference passes
    (same batch sizes, in order) and the same TTT runs timed alone, same run, same threads.

    Returns:
        ``wall_s`` of the table, ``passes``, ``batches``, ``steps``, ``keyframes``, the table's
        own split (``infer_s``, ``ttt_s``, ``metrics_s``), and ``floor_passes_s``,
        ``floor_steps_s``, ``floor_s`` (their sum), ``ratio`` = wall / floor.
    """
    import torch

    from ut3_gym.model.checkpoint import source_model
    from ut3_gym.model.inference import frame_masks, infer, to_tensor
    from ut3_gym.replay.tabulate import Work, compute_table
    from ut3_gym.tasks import get_task
    from ut3_gym.ttt.engine import TTTConfig, TTTEngine
    from ut3_gym.ttt.frames import frame_from_stream
    from ut3_gym.world.stream import make_stream

    torch.set_num_threads(threads)
    spec = get_task(task)
    seed = _first_test_seed(task) if seed is None else seed
    source = source_model()
    ttt = TTTConfig(objective=spec.env.objective)
    stream = make_stream(spec, seed, length)
    engine = TTTEngine(source, ttt)
    engine.adapt(frame_from_stream(stream, 0), 1)  # warm-up: one-time imports and allocations
    work = Work()
    compute_table(spec, seed, length, source, ttt, work=work)

    x = to_tensor(stream.rgb)
    masks = frame_masks(engine.model, stream.seed, list(range(length)), -1, *x.shape[2:])
    t0 = time.perf_counter()
    with torch.no_grad():
        for n in work.batches or []:  # the batch sizes only: which frames does not change the cost
            infer(engine.model, x[length - n :], masks[length - n :])
    passes_s = time.perf_counter() - t0
    ks = tuple(spec.env.ks)
    t0 = time.perf_counter()
    for j in work.keyframes or []:
        engine.adapt_many(frame_from_stream(stream, j), ks)
    steps_s = time.perf_counter() - t0
    floor = passes_s + steps_s
    return {
        **work.__dict__,
        "floor_passes_s": passes_s,
        "floor_steps_s": steps_s,
        "floor_s": floor,
        "ratio": work.wall_s / floor,
        "task": task,
        "seed": seed,
        "length": length,
        "threads": threads,
    }
