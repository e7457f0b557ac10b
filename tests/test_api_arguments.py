"""The Python API below the envs checks its arguments where they enter: by signature
(``ut3_gym._internal.schema.checked``) and by what a type cannot say (shapes, finite values,
orderings). Regression tests of the twenty-sixth probe's open rows and of the argument pass
that followed it (docs/RELIABILITY.md, *The argument pass of the API below the envs*)."""

from __future__ import annotations

import importlib
import typing
from typing import Any

import numpy as np
import pytest
import torch

from tests.model.test_byo_model import TinyNet
from ut3_gym._internal.arguments import CHECKED, ArgumentError, checked
from ut3_gym._internal.schema import SchemaError, call_schema
from ut3_gym.model.calibration import calibrate
from ut3_gym.model.checkpoint import source_from_model
from ut3_gym.model.network import DepthOutput

CHECKED_MODULES = (
    "ut3_gym.agents.registry",
    "ut3_gym.leaderboard.board",
    "ut3_gym.leaderboard.entries",
    "ut3_gym.leaderboard.evaluation",
    "ut3_gym.leaderboard.plots",
    "ut3_gym.leaderboard.report",
    "ut3_gym.leaderboard.statistics",
    "ut3_gym.leaderboard.trace_cache",
    "ut3_gym.tasks.catalog",
    "ut3_gym.tasks.files",
    "ut3_gym.metrics",
    "ut3_gym.model.calibration",
    "ut3_gym.model.checkpoint",
    "ut3_gym.model.evaluate",
    "ut3_gym.replay.tables",
    "ut3_gym.replay.tabulate",
    "ut3_gym.ttt.cost",
    "ut3_gym.ttt.curves",
    "ut3_gym.ttt.engine",
    "ut3_gym.ttt.frames",
    "ut3_gym.world.stream",
)


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def test_every_checked_function_has_a_schema_of_resolved_hints() -> None:
    """An annotation that did not resolve would make its parameter accept anything."""
    for name in CHECKED_MODULES:
        importlib.import_module(name)
    names = {f.__qualname__ for f in CHECKED}
    for must in ("compute_table", "TTTEngine.adapt_many", "compute_errors", "load_checkpoint",
                 "run_leaderboard", "Calibration.quantile_of", "write_table"):  # fmt: skip
        assert must in names
    for fn in CHECKED:
        model = call_schema(fn, hinted=True)
        untyped = [k for k, v in model.model_fields.items() if v.annotation is typing.Any]
        assert untyped in ([], ["stream"]), (fn.__qualname__, untyped)


def test_a_checked_function_names_the_parameter_its_value_and_its_type() -> None:
    @checked
    def f(n: int, ks: list[int] | None = None, path: str | None = None) -> int:
        return n

    assert f(np.int64(3), ks=[np.int64(1), 2]) == 3  # numpy integers are integers
    with pytest.raises(ArgumentError, match=r"^f: n = True: input should be a valid integer; "
                       r"valid: int$"):  # fmt: skip
        f(True)
    with pytest.raises(ArgumentError, match=r"ks = \[1, 2\.5\]: .* \(item 1\); valid: list\[int\]"):
        f(1, ks=[1, 2.5])
    with pytest.raises(ArgumentError, match=r"path = 5: .*; valid: str \| None"):
        f(1, path=5)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match=r"^f: missing a required argument: 'n'"):
        f()  # type: ignore[call-arg]
    with pytest.raises(ValueError) as err:  # a ValueError and a TypeError
        f("1")  # type: ignore[arg-type]
    assert isinstance(err.value, TypeError) and isinstance(err.value, SchemaError)


def _source(net: Any = None) -> Any:
    from ut3_gym.world.stream import make_stream

    torch.manual_seed(0)
    clear = make_stream("Clear", 7, length=3)
    net = net if net is not None else TinyNet()
    return source_from_model(net, calibrate(TinyNet(), [(clear.rgb, clear.seed)]))


def test_the_engine_checks_its_frame_ks_frames_and_weights() -> None:
    from ut3_gym.ttt.engine import DivergedError, TTTEngine
    from ut3_gym.ttt.frames import frame_from_stream
    from ut3_gym.world.stream import make_stream

    engine = TTTEngine(_source())
    stream = make_stream("Night", 0, length=3)
    frame = frame_from_stream(stream, 1)
    for ks in (3, np.array([1, 2]), (k for k in (1, 2)), "12"):
        with pytest.raises(
            ArgumentError, match=r"adapt_many: ks = .*; valid: tuple\[int, \.\.\.\]"
        ):
            engine.adapt_many(frame, ks)  # type: ignore[arg-type]
    nan_state = {k: v.clone() for k, v in engine.source_state.items()}
    nan_state[next(k for k, v in nan_state.items() if v.is_floating_point())].fill_(np.nan)
    with pytest.raises(DivergedError, match=r"weights \[.*\] are not finite: adapted weights"):
        engine.adapt(frame, 0, init=nan_state)  # k = 0 had returned the NaN weights
    bad = {
        "K": (np.zeros((3, 3), np.float32), r"the intrinsics K has focal lengths fx = 0, fy = 0"),
        "T_cur_to_prev": (
            np.eye(3, dtype=np.float32),
            r"the pose T_cur_to_prev has shape \[3, 3\]",
        ),
        "prev_rgb": (stream.rgb[0][:32], r"prev_rgb must be None or uint8 \(64, 224, 3\)"),
        "rgb": (stream.rgb[1].astype(np.float32), r"rgb must be a uint8 array \[H, W, 3\]"),
    }
    for field, (value, message) in bad.items():
        with pytest.raises(ValueError, match=rf"stream 0 frame 1: {message}"):
            engine.adapt(frame._replace(**{field: value}), 1)
    pose = np.eye(4, dtype=np.float32)
    pose[0, 0] = 2.0
    for K, message in (
        (np.diag([1e12, 1e12, 1.0]).astype(np.float32), r"K has focal lengths fx = 1e\+12"),
        (frame.K.astype(np.complex64), r"K is of dtype complex64; valid: real numbers"),
    ):
        with pytest.raises(ValueError, match=message):
            engine.adapt(frame._replace(K=K), 1)
    with pytest.raises(ValueError, match=r"T_cur_to_prev has a rotation that is not orthonormal"):
        engine.adapt(frame._replace(T_cur_to_prev=pose), 1)
    with pytest.raises(ValueError, match=r"given together or not at all"):
        engine.adapt(frame._replace(T_cur_to_prev=None), 1)
    with pytest.raises(ValueError, match=r"infer: 2 images but frames \[0\] \(1 indices\)"):
        engine.infer(stream.rgb[:2], 0, [0])


def test_a_network_negative_or_detached_only_in_ttts_mode_is_refused() -> None:
    """``check_model`` runs the network in eval mode; TTT runs BatchNorm in train mode."""
    from ut3_gym.ttt.engine import TTTConfig, TTTEngine
    from ut3_gym.ttt.frames import frame_from_stream
    from ut3_gym.world.stream import make_stream

    def bn_training(net: Any) -> bool:
        return any(m.training for m in net.modules() if isinstance(m, torch.nn.BatchNorm2d))

    class Negative(TinyNet):
        def predict_depth(self, feats: Any) -> Any:
            out = super().predict_depth(feats)
            return DepthOutput(out.disp, -out.depth) if bn_training(self) else out

    class Detached(TinyNet):
        def predict_depth(self, feats: Any) -> Any:
            out = super().predict_depth(feats)
            return DepthOutput(out.disp.detach(), out.depth.detach()) if bn_training(self) else out

    frame = frame_from_stream(make_stream("Night", 0, length=3), 1)
    with pytest.raises(ValueError, match=r"frame 1: TTT step 1 of 1: the network's depth in TTT "
                       r"mode .* is not positive"):  # fmt: skip
        TTTEngine(_source(Negative())).adapt(frame, 1)
    for objective in ("photo", "photo+mae"):  # the other term's gradient had hidden it
        with pytest.raises(ValueError, match=r"depth in TTT mode is detached from the trained"):
            TTTEngine(_source(Detached()), TTTConfig(objective=objective)).adapt(frame, 1)

    class Raises(TinyNet):
        def predict_depth(self, feats: Any) -> Any:
            return super().predict_depth(feats) if not bn_training(self) else {}["boom"]

    with pytest.raises(ValueError, match=r"TTT mode .* failed: KeyError: 'boom'"):
        TTTEngine(_source(Raises())).adapt(frame, 1)


def test_compute_table_takes_numpy_integers_and_refuses_what_its_types_do_not_allow() -> None:
    from ut3_gym.replay.tabulate import compute_table, tabulated_ttt
    from ut3_gym.tasks import get_task

    spec, source = get_task("Night"), _source()
    ttt = tabulated_ttt(spec)
    for kwargs, message in (
        ({"keyframes": [True]}, r"keyframes = \[True\]: input should be a valid integer"),
        ({"batch": 2.0}, r"batch = 2\.0: input should be a valid integer"),
        ({"spec": "Night"}, r"spec = 'Night': input should be an instance of TaskSpec"),
    ):
        args: dict[str, Any] = {"spec": spec, "seed": 1, "length": 3, "source": source, "ttt": ttt}
        with pytest.raises(ArgumentError, match=rf"^compute_table: {message}"):
            compute_table(**{**args, **kwargs})
    cells, _ = compute_table(spec, np.int64(1), 3, source, ttt, batch=np.int64(2),
                             keyframes=[np.int64(2)])  # fmt: skip
    assert np.isfinite(cells[:3, 0]).all()


def test_metrics_quantiles_and_the_timeline_are_checked() -> None:
    from ut3_gym.leaderboard import run_leaderboard
    from ut3_gym.metrics import compute_errors

    gt = np.full((4, 4), 5.0)
    with pytest.raises(ValueError, match=r"compute_errors: gt, pred and valid must have one shape"):
        compute_errors(gt, np.full((4, 1), 5.0))  # had broadcast into a number
    with pytest.raises(ValueError, match=r"valid: 0 < min_depth < max_depth \[m\]"):
        compute_errors(gt, gt, min_depth=10.0, max_depth=1.0)
    assert compute_errors(gt, gt * 1.1).abs_rel == pytest.approx(0.1)
    with pytest.raises(ValueError, match=r"quantile_of: entropy_mean must be finite"):
        _source().calibration.quantile_of(float("nan"))  # had been 1.0
    with pytest.raises(ValueError, match=r"unknown task 'Nope'"):
        run_leaderboard(timeline=("Nope", 1))
    with pytest.raises(SchemaError, match=r"timeline = \('Night', 5\): stream 5 is not in Night's "
                       r"test split"):  # fmt: skip
        run_leaderboard(timeline=("Night", 5))
    with pytest.raises(ArgumentError, match=r"load_checkpoint: path = 5; valid: str \| Path"):
        from ut3_gym.model.checkpoint import load_checkpoint

        load_checkpoint(5)  # type: ignore[arg-type]


def test_a_table_with_an_abs_rel_no_clipping_allows_is_refused() -> None:
    """A crafted table (correct sha256) of abs_rel 3e38 on every cell had been replayed."""
    from ut3_gym.metrics import ABS_REL_MAX
    from ut3_gym.replay import storage, tables

    table = tables.load_table(tables.SHIPPED_TABLES / "Night" / "100-20.npy")
    cells = np.array(table.data)
    storage.check_cells(cells, table.key.length, len(table.key.ks))  # the shipped one holds
    cells[0, 0] = np.float32(ABS_REL_MAX * 2)
    with pytest.raises(ValueError, match=r"abs_rel above 80000 \(max_depth / min_depth\)"):
        storage.check_cells(cells, table.key.length, len(table.key.ks))


def test_a_pretraining_that_fails_before_its_first_save_leaves_no_work_folder(
    tmp_path: Any,
) -> None:
    """A failed pretrain had left an empty, marked ``<out>.work/``."""
    from dataclasses import replace

    from tests.model.test_pretrain import TINY
    from ut3_gym.model.pretrain import pretrain

    out = tmp_path / "m.pt"
    with pytest.raises(ValueError, match=r"pretraining uses an unshifted task"):
        pretrain(replace(TINY, task="Night"), out=out, progress=False)
    assert not list(tmp_path.iterdir())


def test_an_integer_of_thousands_of_digits_is_named_as_such(tmp_path: Any) -> None:
    """A profile with a 5000-digit integer got Python's ``set_int_max_str_digits`` advice."""
    from ut3_gym._internal.files import read_json, read_toml

    (tmp_path / "p.json").write_text('{"repeats": ' + "9" * 5000 + "}")
    with pytest.raises(ValueError, match=r"p\.json: an integer of 5000 digits; valid: at most 30"):
        read_json(tmp_path / "p.json")
    (tmp_path / "t.toml").write_text("length = " + "9" * 5000 + "\n")
    with pytest.raises(ValueError, match=r"t\.toml: an integer too long to read \(Exceeds") as err:
        read_toml(tmp_path / "t.toml")
    assert "set_int_max_str_digits" not in str(err.value)


def test_save_checkpoint_never_replaces_a_users_file(tmp_path: Any) -> None:
    """``save_checkpoint`` had replaced a user's ``mine.pt`` and ``mine.json``."""
    from ut3_gym.model.checkpoint import save_checkpoint, source_model

    src = source_model()
    for name, sibling in (("mine.pt", None), ("theirs.pt", "theirs.json")):
        target = tmp_path / (sibling or name)
        target.write_text("mine")
        with pytest.raises(FileExistsError, match=r"is no checkpoint this project wrote"):
            save_checkpoint(tmp_path / name, src.model, src.calibration, {})  # type: ignore[arg-type]
        assert target.read_text() == "mine"
    with pytest.raises(ValueError, match=r"must end in \.pt"):
        save_checkpoint(tmp_path / "user.txt", src.model, src.calibration, {})  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"manifest is not plain JSON"):
        save_checkpoint(tmp_path / "n.pt", src.model, src.calibration, {"x": float("nan")})  # type: ignore[arg-type]
    path = tmp_path / "own.pt"
    save_checkpoint(path, src.model, src.calibration, {})  # type: ignore[arg-type]
    save_checkpoint(path, src.model, src.calibration, {"again": 1})  # its own: replaced


def test_sizes_seeds_and_threads_of_the_api_are_bounded(tmp_path: Any) -> None:
    """``tabulate(threads=10**6)`` segfaulted; ``render_stream`` of 10⁶ frames asked for
    40 GiB; a negative stream seed was numpy's message; a NaN prediction scored as "no ground
    truth"; an empty seed list meant every seed; a NaN in ``about`` was written after the
    board ran."""
    from ut3_gym.leaderboard import run_leaderboard
    from ut3_gym.metrics import compute_errors
    from ut3_gym.model.checkpoint import source_model
    from ut3_gym.model.evaluate import eval_source
    from ut3_gym.replay.tabulate import tabulate
    from ut3_gym.tasks import get_task
    from ut3_gym.ttt.engine import TTTEngine
    from ut3_gym.ttt.frames import frame_from_stream
    from ut3_gym.world.stream import make_stream, render_stream

    for threads in (10**6, 0):
        with pytest.raises(ValueError, match=r"tabulate: threads = .* is out of range; valid: 1"):
            tabulate("Clear", [6], length=2, out_dir=tmp_path, threads=threads, progress=False)
    with pytest.raises(ValueError, match=r"tabulate: workers = 0 is out of range"):
        tabulate("Clear", [6], length=2, out_dir=tmp_path, workers=0, progress=False)
    spec = get_task("Clear")
    for seed, length, message in ((0, 10**6, r"length must be"), (0, 1, r"length must be"),
                                  (-1, 3, r"seed must be an integer in 0")):  # fmt: skip
        with pytest.raises(ValueError, match=message):
            render_stream(spec, seed, length)
    stream = make_stream("Clear", 0, length=3)
    engine = TTTEngine(source_model())
    with pytest.raises(ValueError, match=r"stream seed -5; valid: an integer in 0"):
        engine.adapt(frame_from_stream(stream, 1)._replace(stream_seed=-5), 1)
    with pytest.raises(ValueError, match=r"frame indices \[-1, -2\]"):
        engine.infer(stream.rgb[:2], 0, [-1, -2])
    with pytest.raises(ValueError, match=r"infer: .*'s frames: height = 0"):
        engine.infer(stream.rgb[:1, :0, :0], 0, [0])
    with pytest.raises(ValueError, match=r"frame: height = 4096"):
        big = np.zeros((4096, 4096, 3), np.uint8)
        engine.adapt(frame_from_stream(stream, 0)._replace(rgb=big), 1)
    gt = np.full((4, 4), 5.0)
    with pytest.raises(ValueError, match=r"compute_errors: 16 predicted depths .* are NaN"):
        compute_errors(gt, np.full_like(gt, np.nan))
    with pytest.raises(ValueError, match=r"valid is float64; valid: a bool mask"):
        compute_errors(gt, gt, valid=np.full(gt.shape, 0.5))
    with pytest.raises(ValueError, match=r"eval_source: seeds is empty"):
        eval_source(source_model(), ("Clear",), seeds=[], length=3, progress=False)
    with pytest.raises(ValueError, match=r"run_leaderboard: about is not plain JSON"):
        run_leaderboard(out_dir=tmp_path, about={"x": float("nan")}, progress=False)


def test_a_table_of_impossible_entropy_or_fractions_is_refused() -> None:
    from ut3_gym.replay import storage, tables

    table = tables.load_table(tables.SHIPPED_TABLES / "Night" / "100-20.npy")
    T, n_k = table.key.length, len(table.key.ks)
    for column, value, message in (("entropy_std", -5.0, r"a negative entropy_std"),
                                   ("a1", 1.0, r"a1 > a2 or a2 > a3")):  # fmt: skip
        cells = np.array(table.data)
        cells[1, storage.COLUMN_NAMES.index(column)] = value
        cells[1, storage.COLUMN_NAMES.index("a2")] = 0.5 if column == "a1" else cells[1, 5]
        with pytest.raises(ValueError, match=message):
            storage.check_cells(cells, T, n_k)


def test_a_ppo_minibatch_larger_than_its_rollout_is_refused() -> None:
    """``--set batch_size=1000000`` with a 2-step rollout trained on minibatches of 2 and
    recorded 1000000 in the manifest."""
    from ut3_gym.agents.sb3.config import SchedulerConfig

    with pytest.raises(SchemaError, match=r"batch_size = 1000000 is larger than one rollout"):
        SchedulerConfig(n_steps=2, n_envs=1, batch_size=1_000_000, timesteps=2)


def test_profiles_rows_configs_and_calibrations_built_in_code_are_checked() -> None:
    """A profile of −5 ms had been charged as −5; ``Table.row`` returned rows outside the
    table; a ``TTTConfig`` of zero weights trained on 0; a calibration of 1e308 gave τ = −inf;
    a float64 state dict loaded into a float32 network."""
    from ut3_gym.model.calibration import Calibration
    from ut3_gym.model.checkpoint import source_model
    from ut3_gym.replay import tables
    from ut3_gym.ttt.cost import DeviceProfile, load_profile
    from ut3_gym.ttt.engine import TTTConfig, TTTEngine
    from ut3_gym.ttt.frames import frame_from_stream

    with pytest.raises(SchemaError, match=r"DeviceProfile 'x': field 'ms_inference'"):
        DeviceProfile("x", -5.0, {"mae": 1.0}, 1, (64, 224))
    profile = load_profile("reference-cpu2")
    for args, message in (((1, 0, "nope"), r"cost_ms: objective 'nope'"),):
        with pytest.raises(ValueError, match=message):
            profile.cost_ms(*args)
    with pytest.raises(ValueError, match=r"changed = 'no'; valid: True or False"):
        profile.step_cost_ms("mae", 1, "no", 1)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"step_cost_ms: t = -1"):
        profile.step_cost_ms("mae", -1, False, 1)
    table = tables.load_table(tables.SHIPPED_TABLES / "Night" / "100-20.npy")
    assert table.row(None, 3) == 3 and table.row((1, 16), 2) > table.T
    for label, t in ((None, -1), (None, 99), ((5, 1), 1), ((0, 3), 1), ("x", 1), ((True, 1), 1)):
        with pytest.raises(ValueError, match=r"Table\.row: "):
            table.row(label, t)  # type: ignore[arg-type]
    with pytest.raises(SchemaError, match=r"lambda_uss = 0: objective 'mae' would add nothing"):
        TTTConfig(objective="mae", lambda_uss=0.0)
    TTTConfig(objective="mae", lambda_photo=0.0, smoothness=0.0)  # not its term's weights
    with pytest.raises(SchemaError, match=r"TTTConfig: lr is an integer of 401 digits"):
        TTTConfig(lr=10**400)
    with pytest.raises(ValueError, match=r"Calibration\.sorted_mean .* is not finite"):
        Calibration(np.ones(3), np.ones(3), np.array([1e308, 1e308]))
    engine = TTTEngine(source_model())
    doubled = {k: v.double() if v.is_floating_point() else v for k, v in engine.state().items()}
    with pytest.raises(ValueError, match=r"of another shape or dtype"):
        engine.load(doubled)
    with pytest.raises(TypeError, match=r"frame_from_stream: stream is a NoneType"):
        frame_from_stream(None, 0)
    frame = frame_from_stream(__import__("ut3_gym").make_stream("Clear", 0, length=3), 1)
    with pytest.raises(TypeError, match=r"frame is a tuple; valid: a Frame"):
        engine.adapt(tuple(frame), 1)  # type: ignore[arg-type]


def test_find_and_write_table_and_the_board_refuse_a_file_for_a_folder(tmp_path: Any) -> None:
    from ut3_gym.leaderboard import run_leaderboard
    from ut3_gym.replay import tables

    table = tables.load_table(tables.SHIPPED_TABLES / "Night" / "100-20.npy")
    user = tmp_path / "mine.txt"
    user.write_text("mine")
    with pytest.raises(NotADirectoryError, match=r"find_table: tables_dir .* is a file"):
        tables.find_table(table.key, str(user))
    with pytest.raises(ValueError, match=r"find_table: tables_dir is ''"):
        tables.find_table(table.key, "")
    with pytest.raises(NotADirectoryError, match=r"write_table: .*mine\.txt is a file"):
        tables.write_table(user, table.key, np.array(table.data), {})
    with pytest.raises(NotADirectoryError, match=r"mine\.txt is a file; a board is written"):
        run_leaderboard(out_dir=user, progress=False)
    assert user.read_text() == "mine"
