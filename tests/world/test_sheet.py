"""Contact sheets: frames edge to edge (no empty band) and a depth colour bar."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from ut3_gym.world.sheet import DPI, PIXEL_SCALE, contact_sheet
from ut3_gym.world.stream import make_stream


def test_sheet_has_no_empty_band(tmp_path: Path) -> None:
    stream = make_stream("Foggy", seed=0, length=12)
    path = contact_sheet(stream, tmp_path / "sheet.png", n_frames=6)
    img = np.asarray(Image.open(path).convert("L"))
    width = img.shape[1]
    W = stream.rgb.shape[2]
    assert width > 2 * W * PIXEL_SCALE  # two image columns, labels and the colour bar
    assert width < 2 * W * PIXEL_SCALE + 2.5 * DPI
    blank = np.all(img >= 250, axis=1)
    runs = np.diff(np.flatnonzero(np.diff(np.r_[0, blank.astype(int), 0])))[::2]
    assert runs.max() < 0.4 * DPI, "an empty band of more than 0.4 in"
