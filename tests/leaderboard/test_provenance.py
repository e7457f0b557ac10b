"""Provenance: every result names the version, commit, checkpoint, profile, tasks and tables
that produced it (``provenance.json`` and the ``LEADERBOARD.md`` header), and ``ut3-gym info``
prints the same stamp for the install."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path
from typing import Any

import pytest
import torch

from ut3_gym import provenance
from ut3_gym._internal.paths import REPOSITORY, SHIPPED_TABLES
from ut3_gym.leaderboard.report import STAMP_BEGIN, STAMP_END, provenance_markdown, without_stamp
from ut3_gym.replay.tables import TableKey, repack
from ut3_gym.tasks import POLICIES_DIR, tasks
from ut3_gym.ttt.cost import load_profile

torch.set_num_threads(1)

FIELDS = ("format", "version", "commit", "dirty", "checkpoint", "profiles", "tasks", "tables",
          "versions")  # fmt: skip
IN_GIT = (REPOSITORY / ".git").exists()


@pytest.fixture(scope="module")
def clear_stamp() -> dict[str, Any]:
    return provenance.stamp(["Clear"])


def test_the_stamp_has_every_field_and_is_json(clear_stamp: dict[str, Any]) -> None:
    assert tuple(clear_stamp) == FIELDS
    assert json.loads(json.dumps(clear_stamp)) == clear_stamp
    again = provenance.stamp(["Clear"])
    assert json.dumps(again) == json.dumps(clear_stamp), "same install, same bytes"
    assert clear_stamp["version"] == __import__("ut3_gym").__version__
    assert set(clear_stamp["versions"]) == {"ut3_gym", "python", "torch", "numpy", "gymnasium"}
    assert list(clear_stamp["tasks"]) == ["Clear"]
    assert set(clear_stamp["tasks"]["Clear"]) == {"digest", "stream_digest", "profile"}
    assert clear_stamp["profiles"] == {"reference-cpu2": load_profile("reference-cpu2").digest()}
    ckpt = clear_stamp["checkpoint"]
    assert ckpt["shipped"] and ckpt["sha256"] == ckpt["shipped_sha256"]
    assert not Path(ckpt["file"]).is_absolute(), "no machine's path in a stamp"
    tables = clear_stamp["tables"]
    assert tables["count"] == len(tasks()["Clear"].seeds.test)
    assert tables["shipped"] and tables["sha256"] == tables["shipped_sha256"]
    if IN_GIT:
        assert isinstance(clear_stamp["commit"], str) and len(clear_stamp["commit"]) == 40
        assert isinstance(clear_stamp["dirty"], bool)
    else:
        assert clear_stamp["commit"] is None and clear_stamp["dirty"] is None


def test_the_tables_digest_follows_the_set_not_its_order() -> None:
    played = provenance.played_tables({"Clear": [1, 2, 11]})
    assert [p.key.filename() for p in played] == ["Clear/1-100.npy", "Clear/11-100.npy",
                                                  "Clear/2-100.npy"]  # fmt: skip
    whole = provenance.tables_digest(played)
    assert provenance.tables_digest(played[::-1]) == whole
    assert provenance.tables_digest(played[:2]) != whole
    other_cells = [(p.key, p.sha256) for p in played[:2]] + [(played[2].key, "0" * 64)]
    assert provenance.tables_digest(other_cells) != whole
    longer = [(p.key, p.sha256) for p in played[:2]]
    longer.append((TableKey(**{**played[2].key.__dict__, "length": 50}), played[2].sha256))
    assert provenance.tables_digest(longer) != whole


def test_outside_a_checkout_commit_and_dirty_are_none(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(provenance, "REPOSITORY", tmp_path)
    assert provenance.git_state() == (None, None)
    assert provenance.committed_files(["pyproject.toml"]) is None
    s = provenance.stamp(["Clear"], played=[])
    assert s["commit"] is None and s["dirty"] is None
    assert "not run from a git checkout" in "\n".join(provenance_markdown(s))


@pytest.mark.skipif(not IN_GIT, reason="not a git checkout")
def test_committed_files_are_heads() -> None:
    got = provenance.committed_files(["pyproject.toml", "no/such/file"])
    assert got is not None and got["no/such/file"] is None
    head = subprocess.run(
        ["git", "-C", str(REPOSITORY), "show", "HEAD:pyproject.toml"],
        capture_output=True, check=True,
    ).stdout  # fmt: skip
    assert got["pyproject.toml"] == head


def test_the_header_says_what_differs(clear_stamp: dict[str, Any]) -> None:
    text = "\n".join(provenance_markdown(clear_stamp))
    assert "the shipped set" in text and "checkpoint" in text and "differ" not in text
    assert provenance.differences(clear_stamp) == []
    changed = json.loads(json.dumps(clear_stamp))
    changed["checkpoint"]["shipped"] = False
    changed["tables"].update(shipped=False, not_shipped=["Clear/1-100.npy"])
    text = "\n".join(provenance_markdown(changed))
    assert "the checkpoint differs from the shipped one" in text
    assert "tables differ from the shipped set" in text
    assert len(provenance.differences(changed)) == 2
    board = f"# ut3-gym leaderboard\n\n{text}\n\nthe rest\n"
    assert without_stamp(board) == "# ut3-gym leaderboard\n\nthe rest\n"


def test_info_names_every_task(capsys: pytest.CaptureFixture[str]) -> None:
    from ut3_gym.cli.app import main

    assert main(["info"]) == 0
    out = capsys.readouterr().out
    for name in tasks():
        assert name in out
    assert "torch threads: 1" in out and "cache:" in out
    assert main(["info", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert tuple(info["stamp"]) == FIELDS
    assert set(info["stamp"]["tasks"]) == set(tasks())
    assert info["torch_threads"] == torch.get_num_threads()
    shipped = info["tables"]["shipped"]
    for name, spec in tasks().items():
        assert set(shipped[name]) >= {"train", "val", "test"}
        assert shipped[name]["test"] == {"present": len(spec.seeds.test), "stale": 0}
    assert info["stamp"]["tables"]["count"] == sum(len(s.seeds.test) for s in tasks().values())


def _references(folder: Path) -> Path:
    folder.mkdir()
    for name in ("never.toml", "oracle.toml"):
        (folder / name).write_text((POLICIES_DIR / name).read_text())
    return folder


def _board(out: Path, policies: Path) -> tuple[dict[str, Any], str]:
    from ut3_gym.leaderboard import run_leaderboard

    run_leaderboard(
        out_dir=out, policies_dir=policies, task_names=["Clear"], progress=False, speeds=(),
        streams={"Clear": [1, 2]}, clocks=False,
    )  # fmt: skip
    return json.loads((out / "provenance.json").read_text()), (out / "LEADERBOARD.md").read_text()


def test_a_board_writes_its_provenance(tmp_path: Path) -> None:
    stamp, board = _board(tmp_path / "board", _references(tmp_path / "policies"))
    assert tuple(stamp) == (*FIELDS, "board")
    assert stamp["board"]["streams"] == {"Clear": [1, 2]} and stamp["board"]["length"] is None
    assert stamp["tables"]["count"] == 2 and stamp["tables"]["shipped"]
    assert stamp["tables"]["folders"] == {"shipped": 2}
    header = board.split(STAMP_BEGIN, 1)[1].split(STAMP_END, 1)[0]
    assert f"`{provenance.short(stamp['tables']['sha256'])}`: 2 tables, the shipped set" in header
    assert f"checkpoint `{provenance.short(stamp['checkpoint']['sha256'])}`" in header
    assert "reference-cpu2" in header and stamp["version"] in header
    assert STAMP_BEGIN not in without_stamp(board) and "## Clear" in without_stamp(board)
    assert str(tmp_path) not in json.dumps(stamp) + board, "no machine's path"


def test_a_board_on_other_tables_says_so(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The same key with other bytes (a float32 copy of a packed table) is not the shipped
    table: the header says so and the stamp names it."""
    mine = tmp_path / "tables"
    repack(SHIPPED_TABLES / "Clear" / "1-100.npy", "float32", out_dir=mine)
    monkeypatch.setenv("UT3_GYM_TABLES", str(mine))
    stamp, board = _board(tmp_path / "board", _references(tmp_path / "policies"))
    tables = stamp["tables"]
    assert not tables["shipped"] and tables["not_shipped"] == ["Clear/1-100.npy"]
    assert tables["folders"] == {"UT3_GYM_TABLES": 1, "shipped": 1}
    assert tables["sha256"] != tables["shipped_sha256"]
    assert "tables differ from the shipped set" in board


def test_the_fresh_board_names_its_draw(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The fresh-seed board stamps its draw (its streams here: two test streams, so that no
    table is built)."""
    from ut3_gym.leaderboard import fresh, run_leaderboard
    from ut3_gym.replay import tabulate as tabulation

    monkeypatch.setattr(fresh, "fresh_streams", lambda n, draw, names: {"Clear": [1, 2]})
    monkeypatch.setattr(tabulation, "tabulate", lambda *args, **kwargs: [])
    policies = _references(tmp_path / "policies")
    public = run_leaderboard(
        out_dir=tmp_path / "public", policies_dir=policies, task_names=["Clear"],
        progress=False, speeds=(), clocks=False, streams={"Clear": [1, 2]},
    )  # fmt: skip
    fresh.run_fresh(2, 7, tmp_path / "fresh", public, policies, ["Clear"], progress=False)
    stamp = json.loads((tmp_path / "fresh" / "provenance.json").read_text())
    assert stamp["board"]["fresh"] == {"n": 2, "draw": 7}
    assert stamp["board"]["streams"] == {"Clear": [1, 2]}
    assert STAMP_BEGIN in (tmp_path / "fresh" / "LEADERBOARD.md").read_text()
