"""Bring your own model: a second architecture runs through TTT, the env and the tables."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
import torch.nn.functional as F
from torch import Tensor, nn

import ut3_gym  # noqa: F401  (registers the env ids)
from ut3_gym.model.calibration import calibrate
from ut3_gym.model.checkpoint import source_from_model, source_model
from ut3_gym.model.losses import disp_to_depth
from ut3_gym.model.network import DepthOutput, Reconstruction
from ut3_gym.model.protocol import DepthModel, check_model
from ut3_gym.replay.tables import table_key, write_table
from ut3_gym.replay.tabulate import compute_table
from ut3_gym.tasks import get_task
from ut3_gym.ttt.engine import TTTEngine
from ut3_gym.ttt.frames import frame_from_stream
from ut3_gym.world.stream import make_stream

LENGTH = 3


@dataclass(frozen=True)
class TinyConfig:
    mask_ratio: float = 0.5
    mask_patch: int = 8
    norm_pix: bool = True
    norm_patch: int = 8
    min_depth: float = 0.1
    max_depth: float = 80.0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class TinyNet(nn.Module):
    """Not a U-Net: two strided conv stages, one-conv heads, bilinear upsampling."""

    def __init__(self) -> None:
        super().__init__()
        self.config = TinyConfig()
        self.encoder = nn.Sequential(
            nn.Conv2d(3, 8, 3, 2, 1), nn.BatchNorm2d(8), nn.ReLU(),
            nn.Conv2d(8, 16, 3, 2, 1), nn.BatchNorm2d(16), nn.ReLU(),
        )  # fmt: skip
        self.depth_head = nn.Conv2d(16, 1, 3, 1, 1)
        self.ss_head = nn.Conv2d(16, 6, 3, 1, 1)

    def encode(self, x: Tensor) -> list[Tensor]:
        return [self.encoder(x - 0.5)]

    @staticmethod
    def _up(y: Tensor) -> Tensor:
        return F.interpolate(y, scale_factor=4, mode="bilinear", align_corners=False)

    def predict_depth(self, feats: list[Tensor]) -> DepthOutput:
        disp = torch.sigmoid(self._up(self.depth_head(feats[0])))
        return DepthOutput(disp=disp, depth=disp_to_depth(disp, 0.1, 80.0).depth)

    def reconstruct(self, feats: list[Tensor]) -> Reconstruction:
        raw = self._up(self.ss_head(feats[0]))
        return Reconstruction(mu=raw[:, :3], sigma=F.softplus(raw[:, 3:]) + 1e-3)


@pytest.fixture(scope="module")
def tiny_source():
    torch.manual_seed(0)
    net = TinyNet()
    clear = make_stream("Clear", 7, length=4)
    return source_from_model(net, calibrate(net, [(clear.rgb, clear.seed)]))


def test_protocol_is_checked_with_clear_messages() -> None:
    assert isinstance(TinyNet(), DepthModel)
    check_model(TinyNet())
    with pytest.raises(TypeError, match=r"must be a torch\.nn\.Module"):
        check_model(object())
    with pytest.raises(TypeError, match=r"lacks encode, predict_depth, reconstruct"):
        check_model(nn.Linear(2, 2))

    class Wrong(TinyNet):
        def predict_depth(self, feats: list[Tensor]) -> DepthOutput:
            out = super().predict_depth(feats)
            return DepthOutput(out.disp[..., :-1], out.depth[..., :-1])

    with pytest.raises(TypeError, match="predict_depth must return"):
        check_model(Wrong())

    class Bare(TinyNet):
        def encode(self, x: Tensor) -> Any:
            return self.encoder(x)  # a tensor, not a list of features

    with pytest.raises(TypeError, match="batch-first feature tensors"):
        check_model(Bare())


def test_ttt_adapts_a_second_architecture_deterministically(tiny_source) -> None:
    stream = make_stream("Foggy", 2, length=LENGTH)
    engine = TTTEngine(tiny_source)
    a = engine.adapt(frame_from_stream(stream, 1), 2)
    b = TTTEngine(tiny_source).adapt(frame_from_stream(stream, 1), 2)
    assert not a.fell_back
    assert all(torch.equal(a.state[k], b.state[k]) for k in a.state)
    src = tiny_source.model.state_dict()
    assert any(not torch.equal(a.state[k], src[k]) for k in src)  # the weights moved
    # The source weights were never touched.
    assert all(torch.equal(src[k], engine.source_state[k]) for k in src)


def test_env_and_tables_run_on_a_second_architecture(tiny_source, tmp_path) -> None:
    spec = get_task("Foggy")
    assert tiny_source.weights_sha256 != source_model().weights_sha256
    cells, _ = compute_table(spec, 2, LENGTH, tiny_source, TTTEngine(tiny_source).config)
    key = table_key(spec, 2, LENGTH, tiny_source, TTTEngine(tiny_source).config)
    write_table(tmp_path, key, cells, {})
    actions = [1, 0, 6]
    traces = {}
    for backend in ("live", "table"):
        env = gym.make(
            "UT3Stream-Foggy-v0",
            length=LENGTH,
            backend=backend,
            tables=str(tmp_path),
            source=tiny_source,
        )
        obs, _ = env.reset(options={"stream_seed": 2})
        rows = [obs]
        for a in actions:
            obs, reward, *_ = env.step(a)
            rows.append(np.append(obs, reward))
        traces[backend] = rows
    for live, table in zip(traces["live"], traces["table"], strict=True):
        np.testing.assert_allclose(live, table, rtol=1e-5, atol=1e-5)
    with pytest.raises(TypeError, match="source_from_model"):
        gym.make("UT3Stream-Foggy-v0", source=TinyNet())
