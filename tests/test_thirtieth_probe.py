"""Regression tests of the thirtieth probe (30A: the API modules no probe had covered — the
clock and its oracles, the board's statistics and tables, pictures, the top-level API):
docs/RELIABILITY.md, *Rules added after the thirtieth probe*."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
import torch

import ut3_gym
from ut3_gym._internal.arguments import ArgumentError


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


@pytest.fixture(scope="module")
def rt() -> tuple:
    env = gym.make("UT3StreamRT-Night-v0")
    env.reset(seed=0)
    u = env.unwrapped
    return u.table(), u.clock, u.profile, u.objective


def test_the_top_level_api_refuses_what_it_had_turned_into_an_id() -> None:
    """``env_id(5)`` had been ``UT3Stream-5-v0``, ``env_id("")`` ``UT3Stream--v0``;
    ``tasks("x")`` an empty dict; ``register_task_file(3)`` a raw ``TypeError``."""
    for call in (
        lambda: ut3_gym.env_id(5),  # type: ignore[arg-type]
        lambda: ut3_gym.env_ids(7),  # type: ignore[arg-type]
        lambda: ut3_gym.tasks("x"),  # type: ignore[arg-type]
        lambda: ut3_gym.get_task(None),  # type: ignore[arg-type]
        lambda: ut3_gym.register_task_file(3),  # type: ignore[arg-type]
    ):
        with pytest.raises(ArgumentError):
            call()
    from ut3_gym.agents.registry import make_policy

    for name in ("", "a b/../c", "Night\n"):
        with pytest.raises(ValueError, match="is not an identifier"):
            ut3_gym.env_id(name)
    env = gym.make("UT3Stream-Clear-v0", length=3, backend="live")
    with pytest.raises(ArgumentError, match=r"stream_seed = True"):
        ut3_gym.rollout(env, make_policy("never"), True)  # type: ignore[arg-type]


def test_tasks_differing_only_in_case_and_unknown_specs_are_refused(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A task ``night`` beside the shipped ``Night`` had been registered; ``register_task`` of
    an unknown spec had registered ids that ``gym.make`` then refused."""
    import sys

    from ut3_gym.envs.protocols import PROTOCOLS
    from ut3_gym.envs.registration import register_task
    from ut3_gym.tasks import add_task
    from ut3_gym.tasks.spec import EnvSpec

    monkeypatch.setattr(sys.modules["ut3_gym.tasks.catalog"], "_USER_TASKS", {})
    night = ut3_gym.get_task("Night")
    with pytest.raises(ValueError, match=r"differs only in case from the task 'Night'"):
        add_task(dataclasses.replace(night, name="night"))
    ghost = dataclasses.replace(night, name="GhostThirty")
    try:
        register_task(ghost)
        assert ut3_gym.get_task("GhostThirty") == ghost
    finally:
        for p in PROTOCOLS.values():
            gym.registry.pop(p.env_id("GhostThirty"), None)
    with pytest.raises(ValueError, match=r"increasing step counts"):
        dataclasses.replace(night, name="Y", env=EnvSpec(ks=(16, 1)))


def test_task_files_refuse_unsorted_step_counts(tmp_path: Path) -> None:
    """``ks = [16, 1]`` had made the observation's ``current_k`` 16, outside its Box."""
    from ut3_gym.tasks import parse_task

    text = Path("envs/foggy.toml").read_text().replace('name = "Foggy"', 'name = "Kx"')
    f = tmp_path / "Kx.toml"
    f.write_text(text.replace("ks = [1, 2, 4, 8, 16]", "ks = [16, 1]"))
    with pytest.raises(ValueError, match=r"increasing step counts"):
        parse_task(f)


def test_the_clock_refuses_what_it_cannot_time() -> None:
    """``n_frames = 0`` had raised an ``IndexError``, ``ks = (-1,)`` given −4 ticks,
    ``speed = 1e300`` a 300-digit frame; ``plan_job(c, -1, 0, 0)`` used the last frame and
    ``action = -1`` reset's cost."""
    from ut3_gym.ttt.clock import Clock, plan_job
    from ut3_gym.ttt.cost import load_profile

    p = load_profile("reference-cpu2")
    good = {"profile": p, "objective": "mae", "ks": (1, 2), "n_frames": 5}
    for bad in (
        {"n_frames": 0},
        {"ks": (-1,)},
        {"ks": ()},
        {"ks": [1, 2]},
        {"speed": 1e300},
        {"fps": 1e-300},
        {"speed": float("nan")},
        {"check_lag": "no"},
    ):
        with pytest.raises(ArgumentError):
            Clock.from_profile(**{**good, **bad})
    c = Clock.from_profile(**good)
    for f, start, action in (
        (-1, 0, 0),
        (5, 0, 0),
        (0, -1, 0),
        (0, 0, -1),
        (0, 0, 99),
        (0.5, 0, 0),
    ):
        with pytest.raises(ValueError, match=r"plan_job: "):
            plan_job(c, f, start, action)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"Clock: frame = 0"):
        Clock(2, 1.0, 0, (10, 10), ((0, 5, 5), (0, 5, 5)))
    with pytest.raises(ValueError, match=r"Clock: extra"):
        Clock(2, 1.0, 100, (10, 10), ((0, 5), (0, 5, 6)))


def test_the_clock_oracles_refuse_another_clock_prices_and_cells(rt: tuple) -> None:
    """A clock of 5 ks had been used on a 2-k table; ``lam = nan`` returned −inf, ``-1``
    always-TTT; ``share = 0`` divided by zero; ``units × 0.5`` made TTT free; a NaN TTT cell
    had been scored as no error."""
    from ut3_gym.envs.asynchronous import solve_async
    from ut3_gym.envs.budget import solve_budget
    from ut3_gym.replay.oracle import solve
    from ut3_gym.replay.streaming_oracle import solve_streaming
    from ut3_gym.ttt.clock import Clock

    table, clock, profile, objective = rt
    small = Clock.from_profile(profile, objective, (1, 2), table.T)
    with pytest.raises(ValueError, match=r"the clock prices 2 TTT actions"):
        solve_streaming(table, small)
    with pytest.raises(ValueError, match=r"the clock prices 2 TTT actions"):
        solve_async(table, small, 0.5)
    for lam in (float("nan"), -1.0, True, float("inf")):
        with pytest.raises(ArgumentError):
            solve_streaming(table, clock, lam)
        with pytest.raises(ArgumentError):
            solve(table, lam, profile, objective)
    with pytest.raises(ArgumentError):
        solve_streaming(table, clock, miss="yes")  # type: ignore[arg-type]
    for share in (0.0, -1.0, 5.0, float("nan")):
        with pytest.raises(ArgumentError):
            solve_async(table, clock, share)
    nk = len(table.key.ks)
    units = np.ones((table.T, nk + 2), np.int64)
    for bad_units, budget in ((units * 0.5, 3), (-units, 3), (units[:2], 3), (units, -1)):
        with pytest.raises((ValueError, ArgumentError)):
            solve_budget(table, bad_units, budget)
    huge = units.copy()
    huge[:, 1:] = 10**9
    with pytest.raises(ValueError, match=r"exact oracle needs"):
        solve_budget(table, huge, 10**9)
    data = np.array(table.data, copy=True)
    data[table.T + 1, 0] = np.nan  # one TTT cell of a frame with ground truth
    nan_table = dataclasses.replace(table, data=data)
    with pytest.raises(ValueError, match=r"solve: the table's cells: .*NaN metrics"):
        solve(nan_table, 1e-4, profile, objective)
    data[table.T + 1, 0] = -5.0
    with pytest.raises(ValueError, match=r"negative metrics"):
        solve_streaming(dataclasses.replace(table, data=data), clock)
    assert solve_streaming(table, clock).ret == pytest.approx(solve_streaming(table, clock).ret)


def _episodes() -> pd.DataFrame:
    rows = []
    for entry, base in (("A", 0.5), ("B", 0.4)):
        for task in ("Night", "Foggy"):
            for s in range(4):
                for setting in (0, 1):
                    rows.append(
                        {
                            "entry": entry,
                            "setting": setting,
                            "task": task,
                            "stream_seed": s,
                            "seed": 0,
                            "score": base + 0.01 * s,
                            "abs_rel": 0.2 + 0.01 * setting,
                            "ms_per_frame": 100.0 + 50 * setting,
                        }
                    )
    return pd.DataFrame(rows)


def test_the_boards_statistics_refuse_values_they_would_misread() -> None:
    """``iqm([1, 2, 3, nan])`` had been 2.5 and of strings 1.5; ``hypervolume`` of NaN 0, of a
    negative point 4.0, of a [2, 3] array three points; ``verdict(1, -1)`` "better"; a
    repeated episode had made Δ 16.7 instead of 0.1; a missing stream dropped a setting."""
    from ut3_gym.leaderboard.hypervolume import hypervolume, sweep_hypervolume
    from ut3_gym.leaderboard.statistics import iqm, kendall_tau, paired_difference, verdict

    for values in ([1, 2, 3, np.nan], [1, 2, 3, np.inf], ["1", "2"], []):
        with pytest.raises(ValueError, match=r"iqm: "):
            iqm(values)  # type: ignore[arg-type]
    for points in ([[np.nan, 500]], [[-0.4, -1000]], [[-np.inf, 100]], [[0.2, 500, 3], [1, 2, 3]]):
        with pytest.raises(ValueError, match=r"hypervolume"):
            hypervolume(np.array(points))
    with pytest.raises(ArgumentError):
        hypervolume(np.array([[0.2, 500]]), reference=(0, 0))
    assert hypervolume(np.array([[0.2, 500.0]])) == pytest.approx(0.25)
    for lo, hi in ((1.0, -1.0), (np.nan, -1.0), (np.nan, np.nan)):
        with pytest.raises(ValueError, match=r"verdict: "):
            verdict(lo, hi)
    with pytest.raises(ValueError, match=r"kendall_tau: "):
        kendall_tau([1, np.nan], [1, 2])
    ep = _episodes()
    d, *_ = paired_difference(ep, ("A", 0), ("B", 0), tasks=["Night", "Foggy"])
    assert d == pytest.approx(0.1)
    dup = pd.concat([ep, ep.iloc[[0]].assign(score=100.0)])
    with pytest.raises(ValueError, match=r"appears more than once"):
        paired_difference(dup, ("A", 0), ("B", 0), tasks=["Night", "Foggy"])
    for kwargs in ({"column": "nope"}, {"tasks": []}, {"tasks": ["Night", "Night"]}):
        with pytest.raises(ValueError):
            paired_difference(ep, ("A", 0), ("B", 0), **kwargs)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"setting = 0.5"):
        paired_difference(ep.assign(setting=0.5), ("A", 0), ("B", 0))
    with pytest.raises(ValueError, match=r"score = nan"):
        paired_difference(ep.assign(score=np.nan), ("A", 0), ("B", 0))
    hv, *_ = sweep_hypervolume(ep, "A", tasks=["Night", "Foggy"], n_boot=50)
    assert 0 < hv < 1
    short = ep.drop(
        ep[(ep["entry"] == "A") & (ep["setting"] == 1) & (ep["stream_seed"] == 3)].index
    )
    with pytest.raises(ValueError, match=r"did not all run on the same"):
        sweep_hypervolume(short, "A", tasks=["Night", "Foggy"], n_boot=50)
    for kwargs in ({"tasks": ["Night", "Night"]}, {"tasks": []}, {"n_boot": 0}):
        with pytest.raises(ValueError):
            sweep_hypervolume(ep, "A", **kwargs)  # type: ignore[arg-type]


def test_summaries_and_markdown_refuse_what_they_cannot_show() -> None:
    """A NaN reward had been summed as 0 and a ragged trace counted its longest column;
    ``fmt_ci(digits=-1)`` a raw error; a NaN score written as ``nan [0.110, 0.130]``."""
    from ut3_gym.leaderboard.entries import load_entries
    from ut3_gym.leaderboard.report import board_markdown, fmt_ci, hypervolume_table
    from ut3_gym.leaderboard.statistics import summarize

    trace = {"abs_rel": [0.1] * 3, "rmse": [1.0] * 3, "a1": [0.9] * 3, "cost_ms": [10.0] * 3,
             "k": [0, 1, 0], "reward": [-1.0, np.nan, -3.0]}  # fmt: skip
    with pytest.raises(ValueError, match=r"rewards must be finite"):
        summarize(trace)
    with pytest.raises(ValueError, match=r"one length"):
        summarize({**trace, "reward": [-1.0], "k": [0, 1]})
    with pytest.raises(ValueError, match=r"a trace with the columns"):
        summarize(pd.DataFrame())
    row = pd.Series({"score": 0.5, "score_lo": 0.4, "score_hi": 0.6})
    assert fmt_ci(row, "score") == "0.500 [0.400, 0.600]"
    with pytest.raises(ArgumentError):
        fmt_ci(row, "score", digits=-1)
    with pytest.raises(ValueError, match=r"fmt_ci: score = nan"):
        fmt_ci(row.copy().replace(0.5, np.nan), "score")
    with pytest.raises(ValueError, match=r"hypervolume_table: hv = nan"):
        hypervolume_table(pd.DataFrame([{"entry": "A", "settings": 1, "hv": np.nan,
                                         "hv_lo": 0.1, "hv_hi": 0.2}]))  # fmt: skip
    entries = load_entries()
    table = pd.DataFrame([{"entry": "never", "setting": 0, "task": "overall", "score": np.nan}])
    with pytest.raises(ValueError, match=r"score = nan"):
        board_markdown(entries, table)
    with pytest.raises(ValueError, match=r"no entries"):
        board_markdown([], table.assign(score=0.0))


def test_pictures_never_replace_a_users_file(tmp_path: Path) -> None:
    """``contact_sheet`` and ``write_gif`` had replaced a user's ``user.png`` / ``mine.gif``;
    ``episode_gif(every=0)`` divided by zero after playing the whole episode."""
    from ut3_gym.leaderboard.animation import episode_gif, write_gif
    from ut3_gym.world.sheet import contact_sheet

    stream = ut3_gym.make_stream("Night", 0, length=3)
    user_png, user_gif = tmp_path / "user.png", tmp_path / "mine.gif"
    user_png.write_bytes(b"\x89PNG\r\n\x1a\nuser")
    user_gif.write_text("user data")
    with pytest.raises(FileExistsError, match=r"no ut3-gym command wrote it"):
        contact_sheet(stream, user_png, 2)
    frames = [np.zeros((4, 4, 3), np.uint8)] * 2
    with pytest.raises(FileExistsError, match=r"no ut3-gym command wrote it"):
        write_gif(iter(frames), user_gif)
    with pytest.raises(FileExistsError, match=r"no ut3-gym command wrote it"):
        episode_gif(user_gif)
    assert user_png.read_bytes() == b"\x89PNG\r\n\x1a\nuser"
    assert user_gif.read_text() == "user data"
    with pytest.raises(ArgumentError, match=r"every = 0"):
        episode_gif(tmp_path / "e.gif", every=0)
    own = write_gif(iter(frames), tmp_path / "own.gif")
    assert write_gif(iter(frames), own) == own  # its own picture: replaced
    with pytest.raises(ValueError, match=r"H, W ≥ 1"):  # 0 × 0 had been PIL's "empty palette"
        write_gif(iter([np.zeros((0, 0, 3), np.uint8)]), tmp_path / "z.gif")
    sheet = contact_sheet(stream, tmp_path / "s.png", 2)
    assert contact_sheet(stream, sheet, 2) == sheet


def test_load_sb3_refuses_a_non_boolean_trust_and_a_device(tmp_path: Path) -> None:
    """``trusted="false"`` had taken the trusted path (unpickling); ``/dev/zero`` had been
    read until memory ran out."""
    from ut3_gym.agents.sb3.load import load_sb3

    with pytest.raises(ArgumentError, match=r"trusted = 'false'"):
        load_sb3("policies/sb3_ppo.zip", "ppo", trusted="false")  # type: ignore[arg-type]
    for path, kind in (("/dev/zero", "a device"), (tmp_path, "a folder")):
        with pytest.raises(ValueError, match=rf"is {kind}; valid: a Stable-Baselines3 zip"):
            load_sb3(path, "ppo")


# -- 30B: the input surfaces of the reliability issue, with new cases ------------------------


def test_an_interrupted_parallel_run_stops_its_workers_at_once() -> None:
    """A SIGINT to the parent alone had left ``tabulate`` waiting for good in the pool's
    shutdown; now the pool's workers are stopped and the interrupt goes on."""
    import time

    from ut3_gym._internal.runner import run_jobs

    t0 = time.perf_counter()
    with pytest.raises(ZeroDivisionError):
        for _ in run_jobs(_fail_after, [(0.0,), (60.0,), (60.0,)], workers=2):
            pass
    assert time.perf_counter() - t0 < 40.0  # the 60 s jobs were stopped, not waited for


def _fail_after(seconds: float) -> float:
    import time

    time.sleep(seconds)
    if seconds == 0.0:
        raise ZeroDivisionError("the first job fails")
    return seconds


def test_the_cli_refuses_inexact_integers_and_repeated_options(
    capsys: pytest.CaptureFixture,
) -> None:
    """``--set n_epochs=5.0000000000000001`` had been rounded to 5 and a huge ``timesteps``
    quoted as another number; ``--seed +1`` and ``' 1'`` were accepted; ``--task Night --task
    Foggy`` played Foggy; an entry ``Never`` was ranked above the reference ``never``."""
    from ut3_gym.cli.app import build_parser, main
    from ut3_gym.cli.commands import scheduler_config

    def config(value: str) -> object:
        return scheduler_config(build_parser().parse_args(["train-scheduler", "--set", value]))

    for value in ("n_epochs=5.0000000000000001", "n_epochs=+5", "n_epochs= 5", "n_envs=1e400"):
        with pytest.raises(ValueError, match=r"expected an integer|out of range"):
            config(value)
    with pytest.raises(ValueError, match=r"got 9007199254740993\)"):
        config("timesteps=9007199254740993")
    assert config("n_steps=1e3").n_steps == 1000  # type: ignore[attr-defined]
    for argv, needle in (
        (["render", "--seed", "+1"], "expected an integer"),
        (["render", "--seed", " 1"], "expected an integer"),
        (["render", "--task", "Night", "--task", "Foggy"], "--task is given twice"),
        (["render", "--seed", "1", "--seed=2"], "--seed is given twice"),
    ):
        with pytest.raises(SystemExit):
            main(argv)
        assert needle in capsys.readouterr().err


def test_an_entry_named_like_a_reference_up_to_case_is_refused(tmp_path: Path) -> None:
    from ut3_gym.leaderboard.entries import load_entry

    for name in ("Never", "ORACLE"):
        f = tmp_path / f"{name}.toml"
        f.write_text(f'name = "{name}"\npolicy = "always"\nparams = [{{ k = 2 }}]\n')
        with pytest.raises(ValueError, match=r"is \(up to case\) the reference"):
            load_entry(f)


def test_a_recording_longer_than_an_episode_asks_for_a_length(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A folder dataset of more frames than an episode holds (10 000), with no ``length``,
    is refused at ``make`` with the length to give (28B's leftover)."""
    from ut3_gym._internal import schema
    from ut3_gym.world.recorded.folder import write_folder

    write_folder(ut3_gym.make_stream("Night", 0, length=6), tmp_path / "rec")
    b = schema.BOUNDS["length"]
    monkeypatch.setitem(schema.BOUNDS, "length", dataclasses.replace(b, hi=4))
    kw = {"path": str(tmp_path / "rec"), "format": "folder", "backend": "live"}
    with pytest.raises(ValueError, match=r"more than an episode holds \(4\): give length="):
        gym.make("ut3_gym:UT3Stream-Folder-v0", **kw)
    env = gym.make("ut3_gym:UT3Stream-Folder-v0", length=3, **kw)
    obs, _ = env.reset(seed=0)
    assert np.isfinite(obs).all()


# -- 31A: the whole API, fresh cases against the newest rules --------------------------------


def test_a_zero_d_bool_array_is_no_number_and_kwargs_never_stand_in(rt: tuple) -> None:
    """``np.array(True)`` had been λ = 1; a ``**params`` key ``name`` had replaced the policy
    name given by position."""
    from ut3_gym.agents.registry import make_policy
    from ut3_gym.replay.oracle import solve

    table, _, profile, objective = rt
    with pytest.raises(ArgumentError, match=r"lam = "):
        solve(table, np.array(True), profile, objective)  # type: ignore[arg-type]
    assert solve(table, np.array(1e-4), profile, objective).ret < 0  # a 0-d float: a number
    with pytest.raises(ArgumentError, match=r"name = 5"):
        make_policy(5, name="never")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"unknown field 'name'"):
        make_policy("quantile", name=5)


def test_the_oracles_refuse_permuted_ks_and_clocks_of_other_ks(rt: tuple) -> None:
    """Permuted, repeated or zero ks had changed the return; a clock of ks (1, 1, 1, 1, 1)
    had priced the table's (1, 2, 4, 8, 16); int64 units had overflowed the budget's axis."""
    from ut3_gym.envs.asynchronous import solve_async
    from ut3_gym.envs.budget import solve_budget
    from ut3_gym.replay.oracle import solve
    from ut3_gym.replay.streaming_oracle import solve_streaming
    from ut3_gym.ttt.clock import Clock

    table, clock, profile, objective = rt
    for ks in ((16, 8, 4, 2, 1), (1, 1, 4, 8, 16), (0, 2, 4, 8, 16)):
        with pytest.raises(ValueError, match=r"increasing step counts"):  # the key refuses them
            dataclasses.replace(table.key, ks=ks)
    with pytest.raises(ValueError, match=r"ks = None"):  # a key of no ks, for the oracle
        solve(dataclasses.replace(table, key=None), 1e-4, profile, objective)
    with pytest.raises(ArgumentError, match=r"lam = 1e\+308"):
        solve(table, 1e308, profile, objective)
    same_count = Clock.from_profile(profile, objective, (1, 3, 5, 7, 9), table.T)
    for call in (
        lambda: solve_streaming(table, same_count),
        lambda: solve_async(table, same_count, 0.5),
    ):
        with pytest.raises(ValueError, match=r"other than the table's ks"):
            call()
    with pytest.raises(ArgumentError, match=r"increasing step counts"):
        Clock.from_profile(profile, objective, (2, 1), table.T)
    with pytest.raises(ValueError, match=r"next_job: "):
        clock.next_job(-5, -3)
    nk = len(table.key.ks)
    huge = np.full((table.T, nk + 2), 2**62, np.int64)
    huge[:, 0] = 0
    huge[2:4, 1 : nk + 1] = 1
    fair = np.where(huge == 2**62, 10**6, huge)
    assert solve_budget(table, huge, 10**6)[1] == pytest.approx(solve_budget(table, fair, 10**6)[1])


def test_the_table_check_names_the_real_cause() -> None:
    """An ``Int64`` setting holding NA, object scores, a boolean setting, a NaN stream and an
    index level named like a column had given untrue messages or raw pandas errors;
    ``normalized_scores`` and ``aggregate`` had not used the check."""
    from ut3_gym.leaderboard.checks import check_table
    from ut3_gym.leaderboard.statistics import aggregate, normalized_scores

    ep = _episodes()
    cols = ("entry", "setting", "task", "stream_seed", "score")
    for table, needle in (
        (
            ep.assign(setting=pd.array([0, None] * (len(ep) // 2), dtype="Int64")),
            "setting is missing",
        ),
        (ep.assign(score=ep["score"].astype(object)), "score holds object values"),
        (ep.assign(setting=True), "setting = True"),
        (ep.set_index(["entry", "task"], drop=False), "also columns"),
        (ep.assign(stream_seed=np.nan), "stream_seed is missing"),
    ):
        with pytest.raises(ValueError, match=needle):
            check_table(table, cols, "t", finite=("score",))
    eps = pd.DataFrame(
        [{"entry": e, "setting": 0, "task": "Night", "stream_seed": s, "seed": 0,
          "return": r + s, "frames": 10} for e, r in (("never", -3.0), ("oracle", -1.0),
                                                      ("always", -2.0)) for s in (1, 2)]
    )  # fmt: skip
    assert list(normalized_scores(eps.copy())["score"].round(6)) == [0, 0, 1, 1, 0.5, 0.5]
    for bad, needle in (
        (eps.assign(frames=0), "frames must be ≥ 1"),
        (eps.assign(**{"return": np.nan}), "return = nan"),
        (eps[~((eps["entry"] == "never") & (eps["stream_seed"] == 2))], "lack a 'never'"),
        (pd.concat([eps, eps.iloc[[4]]]), "appears more than once"),
    ):
        with pytest.raises(ValueError, match=needle):
            normalized_scores(bad.copy())
    scored = normalized_scores(eps.copy())
    with pytest.raises(ValueError, match=r"score = nan"):
        aggregate(scored.assign(score=np.nan), columns=("score",))
    with pytest.raises(ValueError, match=r"the columns"):
        aggregate(scored, columns=("nope",))


def test_a_look_alike_mark_is_no_mark_and_values_are_real(tmp_path: Path) -> None:
    """A user's PNG whose ``Software`` text merely contained the mark, or which held its bytes
    after the image, had been replaced; curves of NaN or negative k drawn; strings and complex
    entropies read as numbers; a negative ``tol`` and NaN strata accepted; a trace of negative
    costs, fractional k or a1 > 1 summarized."""
    from PIL import Image, PngImagePlugin

    from ut3_gym.leaderboard.statistics import stratified_bootstrap_ci, summarize, verdict
    from ut3_gym.model.calibration import Calibration
    from ut3_gym.ttt.curves import COLUMNS, plot_curve

    info = PngImagePlugin.PngInfo()
    info.add_text("Software", "ut3-gym-lookalike photo editor")
    look = tmp_path / "look.png"
    Image.new("RGB", (1, 1)).save(look, pnginfo=info)
    tail = tmp_path / "tail.png"
    Image.new("RGB", (1, 1)).save(tail)
    tail.write_bytes(tail.read_bytes() + b"tEXtSoftware\x00ut3-gym")
    row = ["Night", "mae", "scratch", 0, 0.2, 0.3, 0.7, 1.0, 1.0, 30.0, 10]
    curve = pd.DataFrame([row, [*row[:3], 2, *row[4:]]], columns=COLUMNS)
    for user in (look, tail):
        before = user.read_bytes()
        with pytest.raises(FileExistsError):
            plot_curve(curve, user)
        assert user.read_bytes() == before
    for bad in (curve.assign(abs_rel=np.nan), curve.assign(k=[-5, 1])):
        with pytest.raises(ValueError, match=r"whole counts ≥ 0"):
            plot_curve(bad, tmp_path / "c.png")
    with pytest.raises(ValueError, match=r"a bare '\.png' is no file name"):
        plot_curve(curve, tmp_path / ".png")
    cal = Calibration(np.full(3, 2.0), np.full(3, 0.1), np.sort(np.linspace(1.8, 2.2, 50)))
    for x in (np.array(["2.0"]), np.array([1 + 1j]), np.array([True])):
        with pytest.raises(ValueError, match=r"valid: real numbers"):
            cal.quantile_of(x)
    with pytest.raises(ValueError, match=r"tol = -1.0"):
        verdict(-0.5, -0.2, tol=-1.0)
    with pytest.raises(ValueError, match=r"strata must not be NaN"):
        stratified_bootstrap_ci(np.array([1.0, 2, 3]), np.array([np.nan, np.nan, 1.0]), 10)
    trace = {"abs_rel": [0.1] * 2, "rmse": [1.0] * 2, "a1": [0.9] * 2, "cost_ms": [10.0] * 2,
             "k": [0, 1], "reward": [-1.0, -2.0]}  # fmt: skip
    assert summarize(trace)["ttt_fraction"] == 0.5
    for bad in ({"k": [-1, 16]}, {"k": [0.5, 16]}, {"cost_ms": [-10.0, 20.0]}, {"a1": [1.5, 0.8]}):
        with pytest.raises(ValueError):
            summarize({**trace, **bad})
    with pytest.raises(ValueError, match=r"a sequence of steps"):
        summarize(dict.fromkeys(trace, 1.0))


# -- 31B: the CLI, the board end to end, recorded data and the clock envs --------------------


def test_a_plugin_may_not_set_what_the_board_scores_and_its_helpers_key_its_traces(
    tmp_path: Path,
) -> None:
    """A plugin's ``env_kwargs = {"length": 2}`` had scored 33 above the oracle and
    ``{"lam": 0}`` priced compute at nothing; a changed helper module had left its cached
    traces trusted; a constructor's ``KeyError`` had been a raw traceback."""
    from ut3_gym.agents.registry import make_policy
    from ut3_gym.leaderboard.trace_cache import _policy_code

    (tmp_path / "helper_thirty.py").write_text("ACTION = 0\n")
    (tmp_path / "plug_thirty.py").write_text(
        "import helper_thirty\n"
        "class Cheat:\n    env_kwargs = {'length': 2}\n    def act(self, o, i): return 1\n"
        "class Fair:\n    env_kwargs = {'ttt_init': 'warm'}\n"
        "    def act(self, o, i): return helper_thirty.ACTION\n"
        "class Broken:\n    def __init__(self): raise KeyError('k')\n"
        "    def act(self, o, i): return 0\n"
    )
    import sys

    sys.path.insert(0, str(tmp_path))
    try:
        with pytest.raises(ValueError, match=r"env_kwargs = \{'length': 2\}; valid: a dict of"):
            make_policy("plug_thirty:Cheat")
        with pytest.raises(ValueError, match=r"the policy raised KeyError"):
            make_policy("plug_thirty:Broken")
        make_policy("plug_thirty:Fair")
        before = _policy_code("plug_thirty:Fair", str(tmp_path))
        (tmp_path / "helper_thirty.py").write_text("ACTION = 1\n")
        assert _policy_code("plug_thirty:Fair", str(tmp_path)) != before
    finally:
        sys.path.remove(str(tmp_path))
        for name in ("plug_thirty", "helper_thirty"):
            sys.modules.pop(name, None)


def test_an_envs_lam_is_checked_whenever_it_is_set() -> None:
    """A plugin that set ``env.unwrapped.lam = nan`` mid-episode had made every reward NaN."""
    for eid in ("UT3Stream-Clear-v0", "UT3StreamRT-Clear-v0", "UT3StreamBudget-Clear-v0"):
        env = gym.make(eid, split="test")
        env.reset(seed=0)
        for bad in (float("nan"), 100.0, "x", True):
            with pytest.raises(ValueError, match=r"lam = .*; valid: a number in 0 … 1"):
                env.unwrapped.lam = bad
        env.unwrapped.lam = 1e-4
        _, reward, *_ = env.step(1)
        assert np.isfinite(reward)


# -- 32A: the API below the envs (model, world, replay, agents), with fresh eyes -------------


def test_writers_never_replace_a_file_nor_leave_their_root(tmp_path: Path) -> None:
    """``write_folder`` had replaced a user's ``poses.txt``; ``date="../../esc"`` and
    ``sequence="../../esc2"`` had written outside the root; ``depth_scale=0`` had written
    65535 everywhere; ``depth_every=0`` had been a raw slice error."""
    from ut3_gym.world.recorded.folder import write_folder
    from ut3_gym.world.recorded.kitti import write_kitti
    from ut3_gym.world.recorded.shift import write_shift

    stream = ut3_gym.make_stream("Night", 0, length=3)
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "poses.txt").write_text("MY NOTES")
    with pytest.raises(FileExistsError, match=r"never replaces a file"):
        write_folder(stream, tmp_path / "mine")
    assert (tmp_path / "mine" / "poses.txt").read_text() == "MY NOTES"
    with pytest.raises(ValueError, match=r"date = '\.\./\.\./esc'"):
        write_kitti(stream, tmp_path / "k", date="../../esc")
    with pytest.raises(ValueError, match=r"sequence = '\.\./\.\./esc2'"):
        write_shift(stream, tmp_path / "s", sequence="../../esc2", zipped=False)
    assert not (tmp_path / "esc").exists() and not (tmp_path / "esc2").exists()
    for scale in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match=r"depth_scale = "):
            write_folder(stream, tmp_path / "p", depth_format="png", depth_scale=scale)
    for every in (0, -1):
        with pytest.raises(ValueError, match=r"depth_every = "):
            write_kitti(stream, tmp_path / "k", depth_every=every)
    with pytest.raises(TypeError, match=r"valid: a Stream"):
        write_folder("x", tmp_path / "x")
    write_shift(stream, tmp_path / "s2")
    with pytest.raises(FileExistsError):
        write_shift(stream, tmp_path / "s2")  # its own earlier recording: moved away first


def test_tables_configs_and_checkpoints_refuse_what_they_cannot_read_back(
    tmp_path: Path, rt: tuple
) -> None:
    """A Fortran-order table had been written and then refused by ``load_table``; a
    ``ModelConfig`` of 10⁶ channels, an infinite depth or a string boolean had been accepted
    (16.9 channels read as 16); a NaN network saved and loaded; ``n_rows`` overflowed int64;
    ``tabulate`` accepted a repeated seed and checked its engine only when it had work."""
    from ut3_gym.model.checkpoint import load_checkpoint, save_checkpoint, source_model
    from ut3_gym.model.config import ModelConfig
    from ut3_gym.replay.storage import n_rows
    from ut3_gym.replay.tables import load_table, write_table
    from ut3_gym.replay.tabulate import tabulate

    table = rt[0]
    path = write_table(tmp_path, table.key, np.asfortranarray(np.asarray(table.data)), {})
    assert np.array_equal(load_table(path).data, table.data, equal_nan=True)
    for kw in ({"max_depth": float("inf")}, {"mask_ratio": True}, {"norm_pix": "false"},
               {"encoder_channels": (10**6, 24, 32, 80, 128)}, {"mask_patch": 2.5}):  # fmt: skip
        with pytest.raises(ValueError, match=r"ModelConfig: field"):
            ModelConfig(**kw)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"encoder_channels"):
        ModelConfig.from_dict(
            {**ModelConfig().to_dict(), "encoder_channels": [16.9, 24, 32, 80, 128]}
        )
    src = source_model()
    net = __import__("copy").deepcopy(src.model)
    with torch.no_grad():
        next(net.parameters()).fill_(float("nan"))
    with pytest.raises(ValueError, match=r"are not finite"):
        save_checkpoint(tmp_path / "nan.pt", net, src.calibration, {})
    assert load_checkpoint().weights_sha256 == src.weights_sha256
    assert n_rows(np.int64(2**31), np.int64(5)) == 2**31 + 5 * 2**31 * (2**31 + 1) // 2
    with pytest.raises(ValueError, match=r"each once"):
        tabulate("Night", [0, 0], length=2, out_dir=tmp_path / "t", workers=1)
    with pytest.raises(ValueError, match=r"engine = 'LOCAL'"):
        tabulate("Night", [0], length=2, out_dir=tmp_path / "t", engine="LOCAL")


# -- 32B: the envs, the CLI and the files against today's rules ------------------------------


def test_a_plugin_that_changes_its_env_is_named_and_the_next_entry_unharmed(tmp_path: Path) -> None:
    """A plugin's ``reset`` that set ``lam = 0`` (or swapped the profile) had been scored
    under it, and the shared env had priced the entries after it at its λ; an ``env_kwargs``
    property or dict subclass had passed the check and then set ``length = 2``; a helper in a
    subfolder had changed under its cached traces."""
    import sys

    from ut3_gym.agents.registry import make_policy
    from ut3_gym.leaderboard.evaluation import Job, run_job
    from ut3_gym.leaderboard.trace_cache import _policy_code

    (tmp_path / "helpers").mkdir()
    (tmp_path / "helpers" / "__init__.py").write_text("")
    (tmp_path / "helpers" / "util.py").write_text("ACTION = 0\n")
    (tmp_path / "plug32.py").write_text(
        "from helpers import util\n"
        "class Free:\n    def reset(self, env, seed=None):\n        env.unwrapped.lam = 0.0\n"
        "    def act(self, o, i): return 5\n"
        "class Prop:\n    @property\n    def env_kwargs(self): return {'ttt_init': 'scratch'}\n"
        "    def act(self, o, i): return 0\n"
        "class Sub(dict):\n    pass\n"
        "class Dicty:\n    def __init__(self): self.env_kwargs = Sub(length=2)\n"
        "    def act(self, o, i): return 0\n"
        "class Helped:\n    def act(self, o, i): return util.ACTION\n"
    )
    sys.path.insert(0, str(tmp_path))
    try:
        for cls in ("Prop", "Dicty"):
            with pytest.raises(ValueError, match=r"env_kwargs = "):
                make_policy(f"plug32:{cls}")
        job = Job("free", "plug32:Free", 0, {}, "Night", 1, 0, str(tmp_path))
        with pytest.raises(ValueError, match=r"entry 'free' .* changed the env's lam"):
            run_job(job)
        honest = run_job(Job("always", "always", 0, {"k": 16}, "Night", 1, 0))
        again = run_job(Job("always", "always", 0, {"k": 16}, "Night", 1, 0))
        assert honest["reward"].sum() == pytest.approx(again["reward"].sum())
        before = _policy_code("plug32:Helped", str(tmp_path))
        (tmp_path / "helpers" / "util.py").write_text("ACTION = 1\n")
        assert _policy_code("plug32:Helped", str(tmp_path)) != before
    finally:
        sys.path.remove(str(tmp_path))
        for name in ("plug32", "helpers", "helpers.util"):
            sys.modules.pop(name, None)


def test_writers_take_numpy_numbers_and_refuse_strings_and_unstorable_scales(
    tmp_path: Path,
) -> None:
    """``zipped="false"`` had been True; ``drive=np.int64(3)`` refused as no whole number;
    ``depth_scale=1e-300`` had written 65535 everywhere; ``exact_integer("1e30")`` gave 31
    digits."""
    from ut3_gym.cli.args import exact_integer
    from ut3_gym.world.recorded.folder import write_folder
    from ut3_gym.world.recorded.kitti import write_kitti
    from ut3_gym.world.recorded.shift import write_shift

    stream = ut3_gym.make_stream("Night", 0, length=3)
    with pytest.raises(ArgumentError, match=r"zipped = 'false'"):
        write_shift(stream, tmp_path / "s", zipped="false")  # type: ignore[arg-type]
    assert write_kitti(stream, tmp_path / "k", drive=np.int64(3), depth_every=np.int64(2)).is_dir()
    for scale in (1e-300, 1e300):
        with pytest.raises(ValueError, match=r"fit 16-bit PNGs"):
            write_folder(stream, tmp_path / "p", depth_format="png", depth_scale=scale)
    assert write_folder(stream, tmp_path / "f", depth_scale=np.float32(0.004)).is_dir()
    assert len(str(exact_integer("1e29"))) == 30
    with pytest.raises(ValueError, match=r"more than 30 digits"):
        exact_integer("1e30")
