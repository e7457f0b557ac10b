"""The strict schema layer (ut3_gym/_internal/schema.py) on the entry surface: reliability
rows 1 (a non-boolean ``trusted`` runs nothing), 8 (``seeds = []``), 10 (one-line errors) and 11
(no silent coercion)."""

from __future__ import annotations

import base64
import json
import pickle
import shutil
import zipfile
from pathlib import Path
from typing import Any

import pytest

from ut3_gym._internal.schema import BOUNDS, SchemaError
from ut3_gym.leaderboard.entries import load_entry
from ut3_gym.tasks import POLICIES_DIR


class _Marker:
    """Unpickling this writes a marker file: the code a crafted model file would run."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __reduce__(self) -> tuple[Any, ...]:
        return (exec, (f"open({str(self.path)!r}, 'w').write('ran')",))


def _evil_zip(folder: Path, marker: Path) -> Path:
    """The shipped PPO zip with its ``lr_schedule`` replaced by a pickle that writes ``marker``."""
    out = folder / "evil.zip"
    with zipfile.ZipFile(POLICIES_DIR / "sb3_ppo.zip") as src, zipfile.ZipFile(out, "w") as dst:
        for name in src.namelist():
            blob = src.read(name)
            if name == "data":
                data = json.loads(blob)
                payload = base64.b64encode(pickle.dumps(_Marker(marker))).decode()
                data["lr_schedule"] = {":type:": "<class 'function'>", ":serialized:": payload}
                blob = json.dumps(data).encode()
            dst.writestr(name, blob)
    return out


def _entry(folder: Path, body: str) -> Path:
    path = folder / "entry.toml"
    path.write_text('name = "x"\n' + body)
    return path


@pytest.mark.parametrize(
    "where, value",
    [
        ("params", '"false"'),
        ("params", '"no"'),
        ("params", '"0"'),
        ("params", "[0]"),
        ("params", "0"),
        ("top", '"false"'),
        ("top", '"true"'),
    ],
)
def test_a_non_boolean_trusted_runs_nothing(where: str, value: str, tmp_path: Path) -> None:
    marker = tmp_path / "marker"
    _evil_zip(tmp_path, marker)
    if where == "params":
        body = (
            f'policy = "sb3"\nparams = [{{ path = "evil.zip", algo = "ppo", trusted = {value} }}]\n'
        )
    else:
        body = f'policy = "sb3"\ntrusted = {value}\nparams = [{{ path = "evil.zip" }}]\n'
    with pytest.raises(SchemaError, match="trusted"):
        load_entry(_entry(tmp_path, body))
    assert not marker.exists()


def test_the_crafted_zip_runs_only_when_trusted(tmp_path: Path) -> None:
    """The zip is potent (``trusted = true`` runs it), and without ``trusted`` the safe loader
    rebuilds the schedule instead of unpickling it: nothing runs."""
    marker = tmp_path / "marker"
    _evil_zip(tmp_path, marker)
    load_entry(_entry(tmp_path, 'policy = "sb3"\nparams = [{ path = "evil.zip" }]\n'))
    assert not marker.exists()
    load_entry(
        _entry(tmp_path, 'policy = "sb3"\ntrusted = true\nparams = [{ path = "evil.zip" }]\n')
    )
    assert marker.read_text() == "ran"


@pytest.mark.parametrize(
    "body, needle",
    [
        ('policy = "never"\nseeds = []\n', "seeds"),  # row 8: refused when read, not after work
        ('policy = "never"\nseeds = [-1]\n', "seeds"),
        ('policy = "never"\nseeds = [2.5]\n', "seeds"),
        ('policy = "never"\nparams = [1]\n', "params"),  # row 10
        ('policy = "never"\nparams = []\n', "params"),
        ('policy = "json:NoSuchClass"\n', "NoSuchClass"),
        ('policy = "nope"\n', "valid"),
        ('policy = "never"\nbound = "false"\n', "bound"),  # row 11
        ('policy = "never"\nheadline = 3\n', "headline"),
        ('policy = "never"\nprotocols = ["lambda", "wall"]\n', "protocols"),
        ('policy = "never"\nprotocols = []\n', "protocols"),
        ('policy = "never"\ncolour = "red"\n', "colour"),
        ('policy = "uniform"\nparams = [{ n = 2.9 }]\n', "'n'"),
        ('policy = "uniform"\nparams = [{ n = true }]\n', "'n'"),
        ('policy = "uniform"\nparams = [{ n = 5 }, { n = "5" }]\n', r"params\[1\]"),
        ('policy = "random"\nparams = [{ p = "0.5" }]\n', "'p'"),
        ('policy = "random"\nparams = [{ q = 0.5 }]\n', "valid parameters"),
    ],
)
def test_bad_entries_are_one_line_errors_naming_the_field(
    body: str, needle: str, tmp_path: Path
) -> None:
    path = _entry(tmp_path, body)
    with pytest.raises(ValueError, match=needle) as err:
        load_entry(path)
    assert str(path) in str(err.value) or "policy" in str(err.value)
    assert "\n" not in str(err.value)


def test_every_shipped_entry_passes_the_schema() -> None:
    for path in sorted(POLICIES_DIR.glob("*.toml")):
        load_entry(path)


def test_bounds_are_stated_with_units() -> None:
    for name, b in BOUNDS.items():
        assert b.lo <= b.hi and b.why, name
        with pytest.raises(SchemaError, match=name):
            b.check(b.hi * 2 + 1, name)
        b.check(b.lo, name)


def test_an_entry_folder_copy_is_self_contained(tmp_path: Path) -> None:
    """A copied shipped entry still loads from its own folder (paths resolve beside it)."""
    for name in ("sb3_ppo.toml", "sb3_ppo.zip", "sb3_ppo.json"):
        shutil.copy(POLICIES_DIR / name, tmp_path / name)
    assert load_entry(tmp_path / "sb3_ppo.toml").name
