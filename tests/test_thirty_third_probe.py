"""Regression tests of the thirty-third probe round and of the leftovers it started from
(a clock env's ``clock``, the board's Pareto link, ``RecordedSpec`` and the baselines built in
code): docs/RELIABILITY.md, *Rules added after the thirty-third probe*."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
import torch

from ut3_gym._internal.arguments import ArgumentError


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


@pytest.mark.parametrize("family", ["UT3StreamRT", "UT3StreamAsync", "UT3StreamMiss"])
def test_a_clock_envs_clock_is_checked_whenever_it_is_set(family: str) -> None:
    """``env.unwrapped.clock = None`` had failed at the next step with an AttributeError; a
    clock of three actions on a seven-action env with an IndexError."""
    env = gym.make(f"{family}-Night-v0", length=3)
    env.reset(seed=0)
    u = env.unwrapped
    clock = u.clock
    short = dataclasses.replace(clock, extra=tuple(row[:3] for row in clock.extra))
    for bad, message in ((None, r"clock = None; valid: a ut3_gym"), (short, r"of 3 actions")):
        with pytest.raises(ValueError, match=message):
            u.clock = bad
    assert u.clock is clock
    u.clock = clock  # the env's own clock is taken back
    assert np.isfinite(env.step(0)[1])


def test_the_board_links_only_the_pictures_it_drew(tmp_path: Path) -> None:
    """``write_board`` into a folder without ``pareto.png`` had linked it anyway."""
    from ut3_gym.leaderboard import load_entries
    from ut3_gym.leaderboard.report import board_markdown, write_board

    table = pd.read_csv(Path(__file__).parents[1] / "leaderboard" / "results.csv")
    entries = load_entries()
    assert "pareto.png" in board_markdown(entries, table)
    assert "pareto.png" not in board_markdown(entries, table, pareto=False)
    text = write_board(entries, table, tmp_path).read_text()
    assert "pareto.png" not in text and "timeline.png" not in text


def test_a_recorded_spec_built_in_code_is_held_to_the_task_files_types() -> None:
    """``RecordedSpec(path=3)``, ``depth_scale=True`` / ``inf`` / ``"1"`` had been built (a
    string scale then a raw TypeError)."""
    from ut3_gym.tasks import RecordedSpec

    for kwargs, field in (
        ({"path": 3, "format": "folder"}, "path"),
        ({"path": "", "format": "folder"}, "path"),
        ({"path": "/x", "format": 3}, "format"),
        ({"path": "/x", "format": "folder", "depth_scale": True}, "depth_scale"),
        ({"path": "/x", "format": "folder", "depth_scale": float("inf")}, "depth_scale"),
        ({"path": "/x", "format": "folder", "depth_scale": "1"}, "depth_scale"),
        ({"path": "/x", "format": "folder", "depth_scale": 0.0}, "depth_scale"),
    ):
        with pytest.raises(ValueError, match=rf"RecordedSpec: {field} = "):
            RecordedSpec(**kwargs)  # type: ignore[arg-type]
    assert RecordedSpec("/x", "folder", 0.5).depth_scale == 0.5


def test_baselines_built_in_code_are_checked_as_entries_are() -> None:
    """``Always(k=2.9)``, ``Always(k=True)``, ``Random(p=nan)`` and ``Uniform(init="x")`` had
    been built in code (the entries' check held only for files); the bounds are now one
    annotation read by both."""
    from ut3_gym.agents.baselines import Always, Quantile, Random, Shallow, Uniform
    from ut3_gym.agents.registry import validate_params

    cases = (
        (Always, {"k": 2.9}), (Always, {"k": True}), (Always, {"k": 0}), (Shallow, {"k": "1"}),
        (Random, {"p": float("nan")}), (Random, {"p": 2}), (Uniform, {"init": "x"}),
        (Uniform, {"n": 0}), (Quantile, {"refresh": 10**6}),
        (Quantile, {"reset_below": float("inf")}),
    )  # fmt: skip
    for cls, kwargs in cases:
        name = next(iter(kwargs))
        with pytest.raises(ArgumentError, match=rf"{cls.__name__}.__init__: {name} = "):
            cls(**kwargs)
        with pytest.raises(ValueError, match=rf"field '{name}'"):
            validate_params(cls, kwargs)
    assert Quantile(q=0.9, k=np.int64(4)).k == 4  # a numpy integer is the number it holds
    assert Uniform(3, 2, "warm").env_kwargs == {"ttt_init": "warm"}


# -- probe 33B: the surfaces with new cases --------------------------------------------


def test_an_sb3_network_whose_output_overflows_is_never_ranked(tmp_path: Path) -> None:
    """Every weight 3e38 (finite, so the load's check passed) made the logits NaN; the board
    took action 0 everywhere and ranked the entry as the source model."""
    import torch

    from tests.test_nineteenth_probe import _sb3, _zip
    from ut3_gym.agents.rollout import rollout

    def huge(sd: dict) -> None:
        for name, t in sd.items():
            sd[name] = torch.full_like(t, 3e38)

    policy = _sb3(_zip(tmp_path / "m.zip", weights=huge))
    env = gym.make("UT3Stream-Clear-v0", length=3)
    with pytest.raises(ValueError, match=r"m.zip: its network's output is NaN or infinite"):
        rollout(env, policy, 100)


@pytest.mark.parametrize("dtype", ["int64", "float16", "float64"])
def test_sb3_weights_of_a_dtype_sb3_never_writes_are_refused(tmp_path: Path, dtype: str) -> None:
    """int64 weights had been cast into the float32 network silently."""
    from tests.test_nineteenth_probe import _sb3, _zip

    def cast(sd: dict) -> None:
        for name, t in sd.items():
            sd[name] = t.to(getattr(__import__("torch"), dtype))

    with pytest.raises(ValueError, match=rf"policy.pth holds .*torch.{dtype}.*valid: float32"):
        _sb3(_zip(tmp_path / "w.zip", weights=cast))


def test_numbers_of_other_types_are_refused_not_rounded() -> None:
    """``TTTConfig(lr=Decimal("1e-4"))`` had failed inside torch's Adam at the first TTT
    step; ``lam=torch.tensor(1e-4)`` had been rounded to float32, ``Fraction`` and
    ``Decimal`` taken as floats (pydantic's strict float takes anything with ``__float__``)."""
    from decimal import Decimal
    from fractions import Fraction

    from ut3_gym.ttt.engine import TTTConfig

    for value in (Decimal("0.0001"), Fraction(1, 10000), torch.tensor(1e-4)):
        with pytest.raises(ValueError, match=r"field 'lr': Input should be a valid number"):
            TTTConfig(lr=value)  # type: ignore[arg-type]
        with pytest.raises(ValueError, match=r"field 'lam': Input should be a valid number"):
            gym.make("UT3Stream-Clear-v0", lam=value)
    for family, kwargs in (
        ("UT3StreamRT", {"speed": Decimal("4")}), ("UT3StreamRT", {"fps": torch.tensor(10.0)}),
        ("UT3StreamAsync", {"share": Fraction(1, 2)}),
    ):  # fmt: skip
        with pytest.raises(ValueError, match=rf"field '{next(iter(kwargs))}'"):
            gym.make(f"{family}-Clear-v0", **kwargs)
    assert TTTConfig(lr=np.array(1e-4)).lr == 1e-4  # a 0-d float array is the number it holds
    assert gym.make("UT3Stream-Clear-v0", lam=np.float32(0.5)).unwrapped.lam == 0.5


def test_a_task_files_bad_seed_is_named(tmp_path: Path) -> None:
    """``val = [-7, 8]`` had been "seeds must be at most 100000 integers in 0 … 2147483647",
    naming neither the seed nor its place."""
    from ut3_gym.tasks.files import parse_task

    night = (Path(__file__).parents[1] / "envs" / "night.toml").read_text()
    for seeds, message in (
        ("[-7, 8]", r"seed -7 \(item 0\)"),
        ("[8, 9, 8]", r"seed 8 is given twice"),
    ):
        text = night.replace('name = "Night"', 'name = "Mine"')
        lines = [
            f"val = {seeds}" if line.startswith("val =") else line for line in text.splitlines()
        ]
        (tmp_path / "mine.toml").write_text("\n".join(lines) + "\n")
        with pytest.raises(ValueError, match=message):
            parse_task(tmp_path / "mine.toml")


@pytest.mark.parametrize("edit", [lambda d: -d, lambda d: np.full_like(d, 1e29)])
def test_one_recorded_frame_of_wrong_sign_or_scale_is_refused(tmp_path: Path, edit) -> None:
    """One frame's depth negated (or 1e29 everywhere) had been scored as "no ground truth":
    its cost-only reward beat a scored frame's; the range was checked per sequence only."""
    from ut3_gym.world import make_stream
    from ut3_gym.world.recorded import RecordedDataError, write_folder

    write_folder(make_stream("Night", 1, length=3), tmp_path / "seq")
    first = tmp_path / "seq" / "depth" / "000000.npy"
    np.save(first, edit(np.load(first)))
    env = gym.make("ut3_gym:UT3Stream-Folder-v0", path=str(tmp_path), format="folder",
                   backend="live")  # fmt: skip
    with pytest.raises(RecordedDataError, match=r"frame 0's depth holds values, none in"):
        env.reset(seed=0)


def test_a_task_of_32_by_32_frames_is_refused_when_read(tmp_path: Path) -> None:
    """A 32×32 task loaded; its first TTT step then failed in torch's BatchNorm ("Expected
    more than 1 value per channel") after seconds of work: the 1/32 bottleneck is 1×1."""
    from ut3_gym.tasks.files import parse_task

    night = (Path(__file__).parents[1] / "envs" / "night.toml").read_text()
    text = night.replace('name = "Night"', 'name = "Mine"')
    text = "\n".join(
        "height = 32" if line.startswith("height") else "width = 32" if line.startswith("width")
        else line for line in text.splitlines()
    )  # fmt: skip
    assert "height = 32" in text and "width = 32" in text
    (tmp_path / "mine.toml").write_text(text + "\n")
    with pytest.raises(ValueError, match=r"32×32 px leave the network's 1/32 bottleneck"):
        parse_task(tmp_path / "mine.toml")


# -- probe 33A: the modules no probe had covered -----------------------------------------------


@pytest.mark.parametrize("mark", ["true", "1.0", "1e0", '"1"'])
def test_only_a_boards_own_stamp_marks_a_board_folder(tmp_path: Path, mark: str) -> None:
    """``{"format": true}`` (or 1.0) beside a user's results.csv had made the folder a
    board's, so a board would have replaced the user's file (``True == 1``)."""
    from ut3_gym.leaderboard.board import check_board_folder
    from ut3_gym.leaderboard.report import is_board_folder

    (tmp_path / "provenance.json").write_text(f'{{"format": {mark}}}\n')
    (tmp_path / "results.csv").write_text("mine\n")
    assert not is_board_folder(tmp_path)
    with pytest.raises(FileExistsError, match=r"which no board wrote"):
        check_board_folder(tmp_path)
    (tmp_path / "provenance.json").write_text('{"format": 1}\n')
    assert is_board_folder(tmp_path)


def test_the_provenance_api_refuses_what_it_had_misread() -> None:
    """``stamp("Night")`` had iterated the letters; ``played_tables`` had read ``"1"`` and 1.9
    as seed 1; a path holding a newline had put a second query to git; ``differences({})`` and
    ``short(123)`` had been raw KeyError / TypeError."""
    from ut3_gym import provenance as p

    for call, message in (
        (lambda: p.stamp("Night"), r"stamp: task_names = 'Night'"),
        (lambda: p.stamp(["Night"], played=[1]), r"stamp: played = \[1\]"),
        (lambda: p.stamp(["Night"], source="x"), r"stamp: source = 'x'"),
        (lambda: p.differences({}), r"differences: \{\} is no stamp"),
        (lambda: p.short(123), r"short: digest = 123"),
        (lambda: p.played_tables({"Night": ["1"]}), r"the seeds of task 'Night'"),
        (lambda: p.played_tables({"Night": [1.9]}), r"the seeds of task 'Night'"),
        (lambda: p.committed_files(["README.md\nHEAD:x"]), r"committed_files: path"),
    ):
        with pytest.raises(ValueError, match=message):
            call()
    assert len(p.played_tables({"Night": iter([1, 2])})) == 2  # any iterable of seeds, once


def test_the_boards_table_helpers_name_what_a_table_lacks() -> None:
    """``ranked_rows`` of a setting the entry lacks had been an IndexError; ``task_order``
    without ``regret``, ``hypervolumes`` of no rows and ``side_by_side`` without ``score_lo``
    raw KeyErrors; ``fmt_ci`` printed a CI whose lo exceeds its hi."""
    from ut3_gym.leaderboard import load_entries
    from ut3_gym.leaderboard import report as r
    from ut3_gym.leaderboard.fresh import side_by_side

    table = pd.read_csv(Path(__file__).parents[1] / "leaderboard" / "results.csv")
    entries = load_entries()
    by_name = {e.name: e for e in entries}
    one = table[(table["task"] == "overall") & (table["entry"] == "never")].head(1)
    for call, message in (
        (lambda: r.ranked_rows(one.assign(setting=5), by_name, (("score", 3),)),
         r"entry 'never' has 1 settings; setting 5"),
        (lambda: r.task_order(one.drop(columns=["regret"]), "Clear"), r"columns \['regret'\]"),
        (lambda: r.hypervolumes(entries, pd.DataFrame({"entry": []})), r"columns \['entry'\]"),
        (lambda: r.hypervolumes(entries, pd.DataFrame({"entry": ["zzz"]})), r"no entry of"),
        (lambda: r.fmt_ci(pd.Series({"s": 1.0, "s_lo": 3.0, "s_hi": 2.0}), "s"), r"lo ≤ hi"),
        (lambda: side_by_side(entries, table.drop(columns=["score_lo"]), table),
         r"side_by_side: the public board's"),
    ):  # fmt: skip
        with pytest.raises(ValueError, match=message):
            call()
    assert len(r.ranked_rows(one, by_name, (("score", 3),))) == 1


def test_a_protocol_naming_what_does_not_exist_is_refused_when_registered() -> None:
    """A copy of the λ protocol with ``oracle="nonexistent_method"``, a summary that is no
    function or ``kwargs={"lam": "x"}`` had been registered and joined the board (the
    package's own references were not resolved at registration)."""
    from ut3_gym.envs.protocols import PROTOCOLS, register_protocol

    base = PROTOCOLS["lambda"]
    for i, (change, message) in enumerate((
        ({"oracle": "nonexistent_method"}, r"oracle 'nonexistent_method' is no method"),
        ({"summary": "ut3_gym.leaderboard:nope"}, r"has no attribute 'nope'"),
        ({"kwargs": {"lam": "x"}}, r"kwargs: field 'lam'"),
        ({"board_kwargs": {"lam": "x"}}, r"board_kwargs: field 'lam'"),
    )):  # fmt: skip
        with pytest.raises(ValueError, match=message):
            register_protocol(
                dataclasses.replace(base, name=f"probe{i}", id_prefix=f"Probe{i}", **change)
            )
        assert f"probe{i}" not in PROTOCOLS


def test_the_observation_normalizer_refuses_another_shape() -> None:
    """``ObsNormalizer`` given an observation of another length had failed with numpy's
    broadcast error (or broadcast a length-1 one over every field)."""
    from ut3_gym.agents.sb3.stats import ObsNormalizer

    norm = ObsNormalizer(np.zeros(8), np.ones(8), 1e-8, 10.0)
    for obs in (np.zeros(7), np.zeros(1), np.zeros((1, 8))):
        with pytest.raises(ValueError, match=r"ObsNormalizer: an observation of shape"):
            norm(obs)
    assert norm(np.ones(8)).shape == (8,)


# -- probe 34A: the recorded readers ------------------------------------------------------------


def _folder_env(path: Path, fmt: str) -> gym.Env:
    return gym.make("ut3_gym:UT3Stream-Folder-v0", path=str(path), format=fmt, backend="live")


@pytest.mark.parametrize("edit", ["other", "none"])
def test_a_shift_sequence_has_one_camera(tmp_path: Path, edit: str) -> None:
    """A later frame's label with 5× the focal length had been ignored (the first frame's
    taken); a first frame without intrinsics had taken SHIFT's default camera while every other
    label gave another."""
    import json

    from ut3_gym.world import make_stream
    from ut3_gym.world.recorded import RecordedDataError, write_shift

    write_shift(make_stream("Clear", 1, length=3), tmp_path, zipped=False)
    labels = tmp_path / "det_2d.json"
    data = json.loads(labels.read_text())
    if edit == "other":
        data["frames"][2]["intrinsics"]["focal"][0] *= 5
    else:
        del data["frames"][0]["intrinsics"]
    labels.write_text(json.dumps(data))
    message = "00000020 gives other intrinsics than" if edit == "other" else "00000000 gives none"
    with pytest.raises(RecordedDataError, match=rf"0000-seq frame {message}"):
        _folder_env(tmp_path, "shift").reset(seed=0)


def test_a_kitti_rig_offset_is_bounded(tmp_path: Path) -> None:
    """``P_rect_02``'s translation set to 1e25 had put camera 2 7.7e22 m from camera 0 and
    moved every pose (and reward)."""
    from ut3_gym.world import make_stream
    from ut3_gym.world.recorded import RecordedDataError, write_kitti

    write_kitti(make_stream("Clear", 1, length=3), tmp_path)
    calib = next(tmp_path.rglob("calib_cam_to_cam.txt"))
    lines = calib.read_text().splitlines()
    at = next(i for i, line in enumerate(lines) if line.startswith("P_rect_02:"))
    values = lines[at].split()
    values[4] = "1e25"  # fx·baseline: camera 2's offset along x
    lines[at] = " ".join(values)
    calib.write_text("\n".join(lines) + "\n")
    with pytest.raises(RecordedDataError, match=r"P_rect_02 \(camera 2's offset\) places a"):
        _folder_env(tmp_path, "kitti").reset(seed=0)


def test_recorded_poses_and_depth_say_what_is_wrong(tmp_path: Path) -> None:
    """A reflection (an orthonormal matrix of determinant −1) had been called "not
    orthonormal"; negative depth on half of each frame had been left unscored silently."""
    from ut3_gym.world import make_stream
    from ut3_gym.world.recorded import RecordedDataError, write_folder

    write_folder(make_stream("Night", 1, length=3), tmp_path / "a" / "seq")
    poses = tmp_path / "a" / "seq" / "poses.txt"
    rows = np.loadtxt(poses).reshape(-1, 3, 4) if poses.read_text().count("\n") else None
    assert rows is not None
    rows[:, :, :3] *= -1
    np.savetxt(poses, rows.reshape(len(rows), 12))
    with pytest.raises(RecordedDataError, match=r"pose of frame 0 is a reflection"):
        _folder_env(tmp_path / "a", "folder").reset(seed=0)
    write_folder(make_stream("Night", 1, length=3), tmp_path / "b" / "seq")
    first = tmp_path / "b" / "seq" / "depth" / "000000.npy"
    d = np.load(first)
    d[:, : d.shape[1] // 2] *= -1
    np.save(first, d)
    with pytest.raises(RecordedDataError, match=r"frame 0's depth holds negative values"):
        _folder_env(tmp_path / "b", "folder").reset(seed=0)


# -- probe 34B: today's checks ------------------------------------------------------------------


class _Index:
    """A number type of ``__index__`` only."""

    def __index__(self) -> int:
        return 1

    def __int__(self) -> int:
        return 1


@pytest.mark.parametrize(
    "value", [torch.tensor([1e-4]), np.complex128(1e-4 + 1j), _Index()], ids=str
)
def test_every_foreign_number_is_refused_by_every_number_field(value: object) -> None:
    """A 1-element tensor had been rounded to float32 (``TTTConfig`` kept the tensor), a numpy
    complex lost its imaginary part, a class of ``__index__`` been taken as 1.0."""
    from ut3_gym.agents.baselines import Random
    from ut3_gym.ttt.engine import TTTConfig

    for call in (
        lambda: gym.make("UT3Stream-Foggy-v0", lam=value),
        lambda: Random(p=value),  # type: ignore[arg-type]
        lambda: TTTConfig(lr=value),  # type: ignore[arg-type]
    ):
        with pytest.raises(ValueError, match=r"valid number"):
            call()
    from ut3_gym._internal.schema import _plain

    assert _plain(np.str_("x")) == "x" and type(_plain(np.str_("x"))) is str


@pytest.mark.parametrize("family", ["UT3StreamRT", "UT3StreamAsync"])
def test_a_clock_of_other_frames_is_refused(family: str) -> None:
    """A 2-frame clock set on a 20-frame episode had ended it after one step (RT; then "its
    20 frames were played") or raised a raw IndexError (async)."""
    from ut3_gym.ttt.clock import Clock

    env = gym.make(f"{family}-Foggy-v0")
    env.reset(seed=0)
    env.step(0)
    c = env.unwrapped.clock
    short = Clock(n_frames=2, tick_ms=c.tick_ms, frame=c.frame, inference=c.inference[:2],
                  extra=c.extra[:2])  # fmt: skip
    with pytest.raises(ValueError, match=r"a Clock of 2 frames; valid: a clock of the episode's"):
        env.unwrapped.clock = short
    env.reset(seed=1)
    assert env.unwrapped.clock.n_frames == c.n_frames


def test_a_protocol_of_unknown_keywords_is_refused_when_registered() -> None:
    """``kwargs={"bogus": 1}`` had been registered and failed only at ``gym.make``."""
    from ut3_gym.envs.protocols import PROTOCOLS, register_protocol

    with pytest.raises(ValueError, match=r"kwargs: unknown arguments \['bogus'\]; valid: \["):
        register_protocol(dataclasses.replace(PROTOCOLS["lambda"], name="probe9",
                                              id_prefix="Probe9", kwargs={"bogus": 1}))  # fmt: skip
    assert "probe9" not in PROTOCOLS


def test_the_source_evaluation_counts_each_stream_once_and_names_shapes() -> None:
    """``eval_source`` with a repeated task or seed had counted a stream twice in the means
    and the AUROC; ``stream_errors`` of one frame had read it as a batch of 64 rows."""
    from ut3_gym.model.checkpoint import source_model
    from ut3_gym.model.evaluate import eval_source, stream_errors
    from ut3_gym.world import make_stream

    source = source_model()
    for kwargs, message in (
        ({"tasks": ("Foggy", "Foggy"), "seeds": [0]}, r"tasks repeat 'Foggy'"),
        ({"tasks": ("Foggy",), "seeds": [0, 0]}, r"seeds repeat 0"),
    ):
        with pytest.raises(ValueError, match=message):
            eval_source(source, length=2, progress=False, **kwargs)
    s = make_stream("Clear", 1, length=3)
    with pytest.raises(ValueError, match=r"valid: rgb \[T, H, W, 3\]"):
        stream_errors(source, s.rgb[0], s.depth[0], s.valid[0])
    assert stream_errors(source, s.rgb, s.depth, s.valid).shape == (3, 7)


def test_a_folder_table_without_its_kind_names_kind(tmp_path: Path) -> None:
    """A task file with ``[folder]`` but no ``kind = "folder"`` had said only "field 'shift'
    is required … unknown field 'folder'"."""
    from ut3_gym.tasks.files import parse_task

    (tmp_path / "rec.toml").write_text('name = "Rec"\n[folder]\npath = "."\nformat = "folder"\n')
    with pytest.raises(ValueError, match=r"a \[folder\] table belongs to a recorded task; valid"):
        parse_task(tmp_path / "rec.toml")


# -- probe 35A: cached results after a user's edit, and messages --------------------------------


def test_a_recorded_fingerprint_follows_linked_sequence_folders(tmp_path: Path) -> None:
    """A dataset of linked sequence folders had kept its fingerprint through an edit of every
    depth map (the fingerprint did not follow the links the reader read through), so its
    tables were replayed stale; a link back up is listed once."""
    import os

    from ut3_gym.world import make_stream
    from ut3_gym.world.recorded import write_folder
    from ut3_gym.world.recorded.files import fingerprint

    write_folder(make_stream("Clear", 0, length=3), tmp_path / "rec" / "seq0")
    (tmp_path / "linked").mkdir()
    os.symlink(tmp_path / "rec" / "seq0", tmp_path / "linked" / "seq0")
    os.symlink(tmp_path / "linked", tmp_path / "linked" / "seq0" / "up")  # a loop
    before = fingerprint(tmp_path / "linked")
    assert any(name.startswith("seq0/depth/") for name, _, _ in before)
    first = tmp_path / "rec" / "seq0" / "depth" / "000000.npy"
    np.save(first, np.load(first) * 3)
    os.utime(first, ns=(1, 1))
    assert fingerprint(tmp_path / "linked") != before


def test_a_plugins_traces_are_keyed_by_the_data_files_beside_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A plugin reading its action from a file beside it had replayed its cached trace after
    the file changed (only its *.py files keyed the trace)."""
    import importlib.util
    import os

    from ut3_gym.leaderboard.trace_cache import _plugin_sources

    (tmp_path / "dplug.py").write_text(
        "class D:\n    def act(self, obs, info):\n        return 0\n"
    )
    (tmp_path / "choice.txt").write_text("0\n")
    spec = importlib.util.spec_from_file_location("dplug_probe35", tmp_path / "dplug.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(__import__("sys").modules, "dplug_probe35", module)
    spec.loader.exec_module(module)
    before = _plugin_sources(module.D)
    assert "dplug.py" in before and "choice.txt" in before
    (tmp_path / "choice.txt").write_text("1\n")
    os.utime(tmp_path / "choice.txt", ns=(2, 2))
    assert _plugin_sources(module.D) != before


def test_the_board_refuses_a_warm_init_task_before_any_work(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A warm-init task had played live episodes, then failed with "the oracle needs the
    table of the stream" naming neither task nor entry."""
    import sys

    import ut3_gym
    from ut3_gym.cli import main
    from ut3_gym.envs.protocols import PROTOCOLS
    from ut3_gym.envs.registration import register_task
    from ut3_gym.tasks.spec import EnvSpec

    monkeypatch.setattr(sys.modules["ut3_gym.tasks.catalog"], "_USER_TASKS", {})
    warm = dataclasses.replace(
        ut3_gym.get_task("Night"), name="WarmProbe", env=EnvSpec(init="warm")
    )
    try:
        register_task(warm)
        rc = main(["leaderboard", "--tasks", "WarmProbe", "--speeds", "none", "--no-clocks",
                   "--out", str(tmp_path / "b")])  # fmt: skip
    finally:
        for p in PROTOCOLS.values():
            gym.registry.pop(p.env_id("WarmProbe"), None)
    assert rc == 2
    assert "task WarmProbe uses warm init, which has no table" in capsys.readouterr().err
    assert not (tmp_path / "b").exists()


def test_an_sb3_manifests_config_is_an_object_of_a_known_observation(tmp_path: Path) -> None:
    """A manifest whose config was a list had read as "no config" (a stream-trained model
    played raw); ``observe: null`` had advised setting observe = 'None'."""
    import json
    import shutil

    from ut3_gym.agents.registry import make_policy

    shipped = Path(__file__).parents[1] / "policies"
    manifest = json.loads((shipped / "sb3_ppo_stream_obs.json").read_text())
    for config in ({**manifest["config"], "observe": None}, []):
        shutil.copy(shipped / "sb3_ppo_stream_obs.zip", tmp_path / "m.zip")
        (tmp_path / "m.json").write_text(json.dumps({**manifest, "config": config}))
        with pytest.raises(ValueError, match=r"its manifest's config has .*valid: an object"):
            make_policy("sb3", path=str(tmp_path / "m.zip"), observe="raw")


def test_cli_numbers_follow_the_integers_rule(capsys: pytest.CaptureFixture[str]) -> None:
    """``--set 'gamma= 0.5'`` had been 0.5 while ``' 3'`` was refused as an integer;
    ``learning_rate=1e-400`` been refused as "(got 0.0)"."""
    from ut3_gym.cli.args import number

    for text, message in ((" 0.5", r"got ' 0.5'"), ("0.5 ", r"got '0.5 '"),
                          ("1e-400", r"'1e-400' is too small for a float")):  # fmt: skip
        with pytest.raises(ValueError, match=message):
            number(text)
    assert number("0") == 0.0 and number("1e-3") == 1e-3 and number("-0.0e5") == 0.0


def test_ttt_curve_refuses_what_it_cannot_score_at_once(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``--every 5`` on 3 frames had named the internal ``stream_curve``; a recorded task
    (intensity unknown) failed after loading its stream with "no evaluated frames"."""
    from ut3_gym.cli import main

    rc = main(["ttt-curve", "--task", "Night", "--seeds", "1", "--ks", "1", "--length", "3",
               "--every", "5", "--out", str(tmp_path / "c.csv")])  # fmt: skip
    assert rc == 2 and "--every 5: at most the stream's 3 frames" in capsys.readouterr().err
