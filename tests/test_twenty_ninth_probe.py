"""Regression tests of the twenty-ninth probe (29A: a fresh look at the Python API — curves,
scheduler training, animation, registries, lazy streams, fresh streams, metrics' dtypes):
docs/RELIABILITY.md, *Rules added after the twenty-ninth probe*."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from ut3_gym._internal.schema import SchemaError


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def _curve_csv(path: Path) -> Path:
    from ut3_gym.ttt.curves import COLUMNS

    row = ["Night", "mae", "scratch", 0, 0.2, 0.3, 0.7, 1.0, 1.0, 30.0, 10]
    pd.DataFrame(
        [row, [*row[:3], 2, 0.19, 0.29, 0.71, 1.0, 0.9, 30.0, 10]], columns=COLUMNS
    ).to_csv(path, index=False)
    return path


def test_replot_replaces_neither_its_input_nor_a_users_picture(tmp_path: Path) -> None:
    """``replot("self.png")`` had overwritten its CSV; a user's ``user.png`` beside
    ``user.csv`` had been replaced; a FIFO had hung it."""
    from ut3_gym.ttt.curves import replot

    own = _curve_csv(tmp_path / "self.png")
    with pytest.raises(ValueError, match=r"replot reads a ttt-curve \.csv"):
        replot(own)
    user_csv = _curve_csv(tmp_path / "user.csv")
    (tmp_path / "user.png").write_bytes(b"my precious picture")
    with pytest.raises(FileExistsError, match=r"no ut3-gym command wrote it"):
        replot(user_csv)
    assert (tmp_path / "user.png").read_bytes() == b"my precious picture"
    os.mkfifo(tmp_path / "fifo.csv")
    with pytest.raises(ValueError, match=r"is not a regular file"):
        replot(tmp_path / "fifo.csv")
    (tmp_path / "empty.csv").write_text("")
    with pytest.raises(ValueError, match=r"is not a ttt-curve CSV"):
        replot(tmp_path / "empty.csv")
    bad = pd.read_csv(_curve_csv(tmp_path / "bad.csv")).assign(k=[-5, 1.5])
    bad.to_csv(tmp_path / "bad.csv", index=False)
    with pytest.raises(ValueError, match=r"k are not whole counts"):
        replot(tmp_path / "bad.csv")
    assert replot(_curve_csv(tmp_path / "good.csv")).is_file()
    assert replot(tmp_path / "good.csv").is_file()  # its own picture: replaced


def test_train_scheduler_refuses_a_users_files_before_any_work(tmp_path: Path) -> None:
    from ut3_gym.agents.sb3.config import SchedulerConfig
    from ut3_gym.agents.sb3.train import train_scheduler

    cfg = SchedulerConfig(timesteps=8, n_envs=1, n_steps=8, batch_size=4, n_epochs=1)
    (tmp_path / "mine.json").write_text('{"my": "notes"}')
    with pytest.raises(FileExistsError, match=r"are no scheduler ut3-gym trained"):
        train_scheduler(cfg, tmp_path / "mine.zip", progress=False)
    assert (tmp_path / "mine.json").read_text() == '{"my": "notes"}'
    with pytest.raises(ValueError, match=r"must end in \.zip"):
        train_scheduler(cfg, tmp_path / "notes.txt", progress=False)
    with pytest.raises(TypeError, match=r"cfg = .*: input should be an instance of SchedulerC"):
        train_scheduler({"timesteps": 8}, tmp_path / "x.zip")  # type: ignore[arg-type]


def test_write_gif_replaces_a_link_and_checks_its_frames(tmp_path: Path) -> None:
    from ut3_gym.leaderboard.animation import write_gif

    target = tmp_path / "tgt.txt"
    target.write_text("mine")
    os.symlink(target, tmp_path / "l.gif")
    frames = [np.zeros((8, 8, 3), np.uint8)] * 2
    with pytest.raises(FileExistsError, match="no ut3-gym command wrote it"):
        write_gif(iter(frames), tmp_path / "l.gif")  # a link to a user's file: refused
    own = write_gif(iter(frames), tmp_path / "own.gif")
    os.symlink(own, tmp_path / "m.gif")
    write_gif(iter(frames), tmp_path / "m.gif")  # a link to its own GIF: the link is replaced
    assert target.read_text() == "mine" and not (tmp_path / "m.gif").is_symlink()
    for kwargs, message in (
        ({"fps": 0}, r"fps = 0 is out of range"),
        ({"fps": float("nan")}, r"fps must be a finite number"),
        ({"out": tmp_path / "user.txt"}, r"must end in \.gif"),
    ):
        with pytest.raises(ValueError, match=message):
            write_gif(iter(frames), **{"out": tmp_path / "a.gif", **kwargs})
    with pytest.raises(ValueError, match=r"uint8 RGB arrays \[H, W, 3\] of one shape"):
        write_gif(iter([frames[0], np.zeros((4, 4, 3), np.uint8)]), tmp_path / "b.gif")


def test_registries_hold_records_of_their_declared_types() -> None:
    from ut3_gym.agents.registry import register_policy
    from ut3_gym.envs.protocols import Protocol, register_protocol
    from ut3_gym.world.shifts import SHIFTS, Shift, register_shift

    fog = SHIFTS["fog"].apply
    for shift, message in (
        (Shift("zz29", 5), r"field 'apply': Input should be callable"),  # type: ignore[arg-type]
        (Shift("Fog", fog), r"differs from 'fog' only in case"),
        (Shift("a/b", fog), r"shift name 'a/b' must match"),
        (Shift("yy29", fog, precedence="x"), r"field 'precedence'"),  # type: ignore[arg-type]
    ):
        with pytest.raises(ValueError, match=message):
            register_shift(shift)

    class NoAct:
        name = "never29"

    class Loud:
        name = "Never"

        def act(self, obs: object, info: object) -> int:
            return 15

    with pytest.raises(ValueError, match=r"is no policy class \(a class with act\)"):
        register_policy(NoAct)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"'Never' differs from 'never' only in case"):
        register_policy(Loud)  # type: ignore[arg-type]
    base = {"name": "pa29", "id_prefix": "PA29", "entry_point": "ut3_gym.envs.lam:UT3StreamEnv",
            "description": "d"}  # fmt: skip
    for change, message in (
        ({"kwargs": [1, 2]}, r"field 'kwargs'"),
        ({"nondeterministic": "false"}, r"field 'nondeterministic'"),
        ({"entry_point": "shutil:rmtree"}, r"is no Gymnasium env"),
        ({"id_prefix": "UT3STREAM"}, r"is taken by protocol 'lambda'"),
        ({"board": True, "summary": "os:system"}, r"names its board section"),
    ):
        with pytest.raises(ValueError, match=message):
            register_protocol(Protocol(**{**base, **change}))  # type: ignore[arg-type]


def test_metrics_streams_and_fresh_draws_refuse_what_they_would_misread() -> None:
    from ut3_gym.leaderboard.fresh import fresh_streams
    from ut3_gym.leaderboard.statistics import kendall_tau, stratified_bootstrap_ci
    from ut3_gym.metrics import compute_errors
    from ut3_gym.tasks import get_task
    from ut3_gym.world.lazy import LazyStream

    gt = np.full((4, 4), 10.0)
    for pred, message in (
        (np.full((4, 4), 11 + 50j), r"pred is complex128; valid: real depths"),
        (np.ones((4, 4), bool), r"pred is bool"),
    ):
        with pytest.raises(ValueError, match=message):
            compute_errors(gt, pred)  # complex had lost its imaginary part, bool read as 1 m
    with pytest.raises(ValueError, match=r"median_scaling needs a median prediction > 0"):
        compute_errors(gt, np.zeros((4, 4)), median_scaling=True)
    with pytest.raises(ValueError, match=r"within ±1e150"):
        stratified_bootstrap_ci(np.full(4, 1e308), np.array(["a"] * 4))  # had been (inf, nan)
    with pytest.raises(ValueError, match=r"1-D real numbers"):
        stratified_bootstrap_ci(np.array(1.0), np.array("a"))
    with pytest.raises(ValueError, match=r"kendall_tau: rankings of \(3,\) and \(2,\)"):
        kendall_tau([1, 2, 3], [1, 2])
    foggy = get_task("Foggy")
    for seed, length, message in ((2.9, 4, r"seed must be an integer"),
                                  (1, 10**8, r"length must be an integer")):  # fmt: skip
        with pytest.raises(ValueError, match=message):
            LazyStream(foggy, seed, length)  # type: ignore[arg-type]
    with pytest.raises(SchemaError, match=r"fresh_streams: n = 2000 is out of range"):
        fresh_streams(2000, 0, ["Foggy"])
    with pytest.raises(ValueError, match=r"task_names = \[\]"):
        fresh_streams(1, 0, [])
    assert len(fresh_streams(np.int64(2), 0, ["Foggy"])["Foggy"]) == 2


def test_the_boards_tables_of_hand_made_frames_are_named_not_pandas_errors() -> None:
    from ut3_gym.leaderboard.clock_board import cross_ranks
    from ut3_gym.leaderboard.entries import Entry
    from ut3_gym.leaderboard.generalization import generalization_table, held_out_verdicts
    from ut3_gym.leaderboard.streaming_board import rank_table
    from ut3_gym.ttt.curves import curve_figure

    entries = [Entry("never", "never", ({},))]
    empty = pd.DataFrame()
    for call in (
        lambda: generalization_table(entries, empty),
        lambda: held_out_verdicts(entries, pd.DataFrame({"entry": ["never"]})),
        lambda: rank_table(entries, empty, empty),
        lambda: cross_ranks(entries, {"λ": empty}),
    ):
        with pytest.raises(ValueError, match=r"a table with rows and the columns"):
            call()
    with pytest.raises(ValueError, match=r"curve_figure: a ttt_curve table"):
        curve_figure([1, 2])  # type: ignore[arg-type]
