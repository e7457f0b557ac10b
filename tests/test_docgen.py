"""The generated sections of docs/RESULTS.md and README.md equal what the CSVs give."""

from __future__ import annotations

from pathlib import Path

import pytest

from tools import docgen


@pytest.mark.parametrize("document", docgen.DOCUMENTS)
def test_committed_document_equals_the_generator_output(document: str) -> None:
    text = (docgen.ROOT / document).read_text()
    assert docgen.fill(text, docgen.sections()) == text, (
        f"{document} is stale: run `python -m tools.docgen`"
    )


def test_every_section_is_used_and_every_marker_known() -> None:
    used = set()
    for document in docgen.DOCUMENTS:
        used |= {m["name"] for m in docgen._MARKER.finditer((docgen.ROOT / document).read_text())}
    assert used == set(docgen.sections())


def test_unknown_section_raises() -> None:
    with pytest.raises(KeyError, match="unknown generated section 'nope'"):
        docgen.fill("<!-- begin generated: nope -->\n<!-- end generated: nope -->", {})


def test_check_mode_reports_a_stale_document(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for rel in ("docs", "leaderboard", "leaderboard/fresh", "policies"):
        (tmp_path / rel).mkdir()
    board = [
        f"leaderboard/{name}"
        for name in ("results.csv", "episodes.csv", "streaming.csv", "ranks.csv",
                     "comparisons.csv", "hypervolume.csv", "fresh/side_by_side.csv")
    ]  # fmt: skip
    for rel in ["docs/source.csv", *board, *docgen.DOCUMENTS]:
        (tmp_path / rel).write_bytes((docgen.ROOT / rel).read_bytes())
    for p in (docgen.ROOT / "policies").glob("*.toml"):
        (tmp_path / "policies" / p.name).write_bytes(p.read_bytes())
    for rel in ("docs/ttt_targets.csv", "docs/ttt_sweep.csv"):
        (tmp_path / rel).write_bytes((docgen.ROOT / rel).read_bytes())
    assert docgen.main(["--root", str(tmp_path), "--check"]) == 0
    csv = tmp_path / "docs/source.csv"
    csv.write_text(csv.read_text().replace("0.06944477786621146", "0.07944477786621146"))
    assert docgen.main(["--root", str(tmp_path), "--check"]) == 1
    assert "docs/RESULTS.md" in capsys.readouterr().out
    assert docgen.main(["--root", str(tmp_path)]) == 0
    assert "| Clear | 0.079 |" in (tmp_path / "docs/RESULTS.md").read_text()
