"""The animated episode: a few frames of a table-backed episode written as a GIF."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from ut3_gym.agents.registry import make_policy
from ut3_gym.leaderboard.animation import episode_gif, error_colormap


def test_error_colormap_marks_pixels_without_ground_truth() -> None:
    depth = np.full((2, 3), 10.0, np.float32)
    valid = np.array([[True, True, False], [True, True, True]])
    pred = depth * np.array([1.0, 1.5, 1.0], np.float32)
    rgb = error_colormap(pred, depth, valid)
    assert rgb.shape == (2, 3, 3) and rgb.dtype == np.uint8
    assert (rgb[0, 2] == 128).all()  # grey: no ground truth
    assert rgb[0, 1].sum() > rgb[0, 0].sum()  # larger error, brighter


def test_episode_gif_writes_a_few_frames(tmp_path: Path) -> None:
    path = episode_gif(
        tmp_path / "episode.gif",
        task="Night",
        stream_seed=1,
        entry="always-1",
        policy=make_policy("always", k=1),
        every=1,
        limit=3,
    )
    gif = Image.open(path)
    assert gif.n_frames == 3
    assert 500 < gif.size[0] < 900  # about a README's width
    assert path.stat().st_size < 200_000
