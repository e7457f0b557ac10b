"""The TTT curve: ticks at the measured k, redrawn from a committed CSV without recomputing."""

from __future__ import annotations

import shutil
from pathlib import Path

import matplotlib.pyplot as plt
import pandas as pd
import pytest

from ut3_gym.ttt.curves import curve_figure, main, replot

DOCS = Path(__file__).resolve().parents[2] / "docs"


def test_ticks_label_every_measured_k() -> None:
    fig = curve_figure(pd.read_csv(DOCS / "ttt_curve_night.csv"))
    for ax in fig.axes:
        assert [t.get_text() for t in ax.get_xticklabels()] == [
            "0", "1", "2", "4", "8", "16", "32"
        ]  # fmt: skip
    plt.close(fig)


def test_replot_from_csv(tmp_path: Path) -> None:
    csv = tmp_path / "curve.csv"
    shutil.copy(DOCS / "ttt_warm_foggy.csv", csv)
    assert main([str(csv)]) == 0
    assert (tmp_path / "curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_replot_refuses_another_csv() -> None:
    with pytest.raises(ValueError, match="not a ttt-curve CSV"):
        replot(DOCS / "ttt_sweep.csv")
