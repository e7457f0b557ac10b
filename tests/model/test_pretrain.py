"""Pretraining and checkpoints: a tiny run learns and is reproducible; checkpoints round-trip,
load with weights_only, and fail loudly when missing or damaged."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from ut3_gym.model.checkpoint import (
    SOURCE_CHECKPOINT,
    CheckpointError,
    load_checkpoint,
    sha256_file,
)
from ut3_gym.model.pretrain import PretrainConfig, pretrain, recalibrate

TINY = PretrainConfig(
    n_streams=3,
    stream_length=6,
    n_val_streams=1,
    n_calibration_streams=2,
    calibration_length=7,
    steps=40,
    batch=4,
    warmup=5,
    save_every=15,
    threads=1,
)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
    return out, pretrain(TINY, out=out, progress=False)


def test_tiny_run_reduces_its_loss(tiny: tuple[Path, dict]) -> None:
    _, manifest = tiny
    assert manifest["loss_last"]["depth"] < 0.7 * manifest["loss_first"]["depth"]
    assert manifest["pretrain_config"]["steps"] == 40


def test_run_is_reproducible_and_resumes(tiny: tuple[Path, dict], tmp_path: Path) -> None:
    path, _ = tiny
    # Interrupt a second run after its first save, then resume it: same weights bit for bit.
    out = tmp_path / "again.pt"
    with pytest.raises(KeyboardInterrupt):
        _interrupted(out)
    assert (out.with_suffix(".work") / "state.pt").is_file()
    pretrain(TINY, out=out, progress=False)
    a = torch.load(path, weights_only=True)["state_dict"]
    b = torch.load(out, weights_only=True)["state_dict"]
    assert all(torch.equal(a[k], b[k]) for k in a)


def _interrupted(out: Path) -> None:
    import ut3_gym.model.pretrain as mod

    real = mod.train_step
    calls = {"n": 0}

    def step(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] > 20:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    mod.train_step = step
    try:
        pretrain(TINY, out=out, progress=False)
    finally:
        mod.train_step = real


def test_checkpoint_round_trip_and_manifest(tiny: tuple[Path, dict]) -> None:
    path, manifest = tiny
    src = load_checkpoint(path)
    assert src.sha256 == manifest["sha256"] == sha256_file(path)
    assert len(src.calibration.sorted_mean) == 2 * 7  # two calibration streams of 7 frames
    assert manifest["data"]["calibration_seeds"] == [1098, 1099]  # the last train seeds
    assert not set(manifest["data"]["calibration_seeds"]) & set(manifest["data"]["train_seeds"])
    payload = torch.load(path, weights_only=True)  # plain tensors and containers only
    assert set(payload) == {"config", "state_dict", "calibration"}


def test_recalibrate_keeps_weights_and_rewrites_calibration(tiny, tmp_path: Path) -> None:
    path, _ = tiny
    copy = tmp_path / "copy.pt"
    copy.write_bytes(path.read_bytes())
    copy.with_suffix(".json").write_text(path.with_suffix(".json").read_text())
    before = load_checkpoint(copy)
    manifest = recalibrate(replace(TINY, n_calibration_streams=3), copy, progress=False)
    after = load_checkpoint(copy)
    assert after.weights_sha256 == before.weights_sha256  # tables stay valid
    assert after.sha256 != before.sha256 == sha256_file(path)
    assert manifest["sha256"] == sha256_file(copy)
    assert len(after.calibration.sorted_mean) == 3 * 7
    assert manifest["data"]["calibration_seeds"] == [1097, 1098, 1099]
    with pytest.raises(ValueError, match="disjoint"):
        recalibrate(replace(TINY, n_calibration_streams=998), copy, progress=False)


def test_missing_and_corrupted_checkpoints_name_file_and_command(tiny, tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match=r"nope\.pt.*ut3-gym pretrain"):
        load_checkpoint(tmp_path / "nope.pt")
    path, _ = tiny
    bad = tmp_path / "bad.pt"
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    bad.write_bytes(bytes(data))
    bad.with_suffix(".json").write_text(path.with_suffix(".json").read_text())
    with pytest.raises(CheckpointError, match=r"bad\.pt.*corrupted.*ut3-gym pretrain"):
        load_checkpoint(bad)
    bad.write_bytes(b"not a checkpoint")
    bad.with_suffix(".json").write_text(json.dumps({"sha256": sha256_file(bad)}))
    with pytest.raises(CheckpointError, match=r"cannot be read.*ut3-gym pretrain"):
        load_checkpoint(bad)


def test_shipped_checkpoint_matches_its_manifest() -> None:
    manifest = json.loads(SOURCE_CHECKPOINT.with_suffix(".json").read_text())
    assert manifest["sha256"] == sha256_file(SOURCE_CHECKPOINT)
    assert SOURCE_CHECKPOINT.stat().st_size <= 5 * 2**20
    assert manifest["data"]["task"] == "Clear"
    assert 0.3e6 <= manifest["parameters"] <= 1.5e6
    src = load_checkpoint()
    assert src.model.training is False
