"""The documents: the README stays a short user guide, every relative link resolves, the
changelog has the package version's section, and no document narrates its own history."""

from __future__ import annotations

import inspect
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README_MAX_BYTES = 12_000
"""The README is a user guide; measurements and the long material live in docs/."""
DOCUMENTS = sorted(
    [ROOT / "README.md", ROOT / "CONTRIBUTING.md", ROOT / "CHANGELOG.md", *ROOT.glob("docs/*.md")]
)
HISTORY = re.compile(
    r"this session|(?:the|an?) (?:earlier|previous|later) session|the previous note"
    r"|previous (?:\d+-stream )?board|not drawn|device machine|workplace|busy host because",
    flags=re.I,
)
"""Wording about how a document or a measurement came about rather than about the project."""
README_HISTORY = re.compile(r"\bnow\b|\bprevious(?:ly)?\b|\bcurrently\b|\bthis work\b", re.I)
"""Words the README, a guide without history, does not use at all."""
_FENCE = re.compile(r"^```.*?^```", flags=re.S | re.M)
_LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
_HEADING = re.compile(r"^#{1,6} +(.+?) *$", flags=re.M)


def _prose(path: Path) -> str:
    """The document without its fenced code blocks."""
    return _FENCE.sub("", path.read_text())


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces as hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def _anchors(path: Path) -> set[str]:
    seen: dict[str, int] = {}
    out = set()
    for heading in _HEADING.findall(_prose(path)):
        slug = _slug(heading)
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f"{slug}-{n}")
    return out


def _rel(path: Path) -> str:
    return str(path.relative_to(ROOT))


def test_readme_is_a_short_guide() -> None:
    size = len((ROOT / "README.md").read_bytes())
    assert size <= README_MAX_BYTES, f"README.md is {size} bytes (≤ {README_MAX_BYTES})"


def test_changelog_has_the_package_version_section() -> None:
    from ut3_gym import __version__

    path = ROOT / "CHANGELOG.md"
    assert path.is_file(), "CHANGELOG.md is missing"
    text = path.read_text()
    heading = rf"^## \[{re.escape(__version__)}\] - (?:\d{{4}}-\d{{2}}-\d{{2}}|Unreleased)$"
    assert re.search(heading, text, flags=re.M), f"CHANGELOG.md has no section for {__version__}"
    versions = re.findall(r"^## \[(\d+)\.(\d+)\.(\d+)\]", text, flags=re.M)
    numbers = [tuple(map(int, v)) for v in versions]
    assert numbers == sorted(numbers, reverse=True), "newest version first"
    assert tuple(map(int, __version__.split(".")[:3])) == numbers[0], "the top section"


@pytest.mark.parametrize("path", DOCUMENTS, ids=_rel)
def test_relative_links_resolve_inside_the_repository(path: Path) -> None:
    for target in _LINK.findall(_prose(path)):
        if re.match(r"[a-z]+:", target):  # https:, mailto:
            continue
        assert not target.startswith("/"), f"{_rel(path)}: absolute link {target}"
        file, _, anchor = target.partition("#")
        dest = (path.parent / file).resolve() if file else path
        assert dest.is_relative_to(ROOT), f"{_rel(path)}: {target} leaves the repository"
        assert dest.exists(), f"{_rel(path)}: {target} does not exist"
        if anchor and dest.suffix == ".md":
            assert anchor in _anchors(dest), f"{_rel(path)}: no heading for #{anchor} in {file}"


_NAMED = re.compile(r"`((?:[\w.-]+/)*[\w.-]+\.(?:py|toml|json|md|csv|png|zip|pt))`")
"""A repository file named in prose (`ut3_gym/envs/lam.py`, `test_env.py`)."""
_NOT_OURS = {"det_2d.json", "img.zip", "depth.zip", "state.pt", "-1.png", "9.png", "10.png"}
_NOT_OURS |= {"²5.png"}
"""Names in prose that are examples or a dataset's files, not files of this repository."""


@pytest.mark.parametrize("path", DOCUMENTS, ids=_rel)
def test_files_named_in_prose_exist(path: Path) -> None:
    """A path with a folder must exist from the repository root, the package or beside the
    document; a bare module or test name must be some file's name: docs follow the code's
    moves."""
    names = {p.name for p in ROOT.rglob("*") if ".git" not in p.parts}
    for ref in _NAMED.findall(_prose(path)):
        if ref in _NOT_OURS:
            continue
        if "/" in ref:
            found = any((d / ref).exists() for d in (ROOT, ROOT / "ut3_gym", path.parent))
        else:
            found = ref in names or (path.parent / ref).exists()
        assert found, f"{_rel(path)} names `{ref}`, which is no file of the repository"


@pytest.mark.parametrize("path", DOCUMENTS, ids=_rel)
def test_no_machine_paths(path: Path) -> None:
    found = re.findall(r"(?<![\w.])/(?:work|tmp|root)/\S*", path.read_text())
    assert not found, f"{_rel(path)}: {found}"


@pytest.mark.parametrize("path", [p for p in DOCUMENTS if p.name != "CHANGELOG.md"], ids=_rel)
def test_no_history_wording(path: Path) -> None:
    text = path.read_text()
    found = [m.group(0) for m in HISTORY.finditer(text)]
    if path.name == "README.md":
        found += [m.group(0) for m in README_HISTORY.finditer(text)]
    assert not found, f"{_rel(path)} narrates its history: {found} (history: CHANGELOG.md)"


def test_history_wording_is_caught() -> None:
    for phrase in ("in this session", "the previous note", "the previous board",
                   "on the previous 16-stream board", "an earlier session"):  # fmt: skip
        assert HISTORY.search(phrase), phrase
    assert README_HISTORY.search("the board now separates")
    assert not HISTORY.search("the previous frame, warped")


def test_readme_lists_every_registered_id_and_its_arguments() -> None:
    from ut3_gym.envs.lam import UT3StreamEnv
    from ut3_gym.envs.registration import FOLDER_ID, env_id, make_folder_env, mo_env_id, rt_env_id
    from ut3_gym.envs.streaming import UT3StreamRTEnv

    text = (ROOT / "README.md").read_text()
    table = text.split("\n## Environments", 1)[1].split("\n## ", 1)[0]
    ids = [env_id("Task"), env_id("Task", measured=True), rt_env_id("Task"), mo_env_id("Task")]
    for eid in [*(i.replace("-Task-", "-<Task>-") for i in ids), FOLDER_ID]:
        assert f"`{eid}`" in table, eid
    for fn in (UT3StreamEnv.__init__, UT3StreamRTEnv.__init__, make_folder_env):
        for name, p in inspect.signature(fn).parameters.items():
            if name in ("self", "task") or p.kind is p.VAR_KEYWORD:
                continue
            assert f"`{name}`" in table, f"README's env table lacks the keyword {name!r}"


_XREF = re.compile(r":(?:mod|func|class|data|meth|attr|exc):`~?(ut3_gym[\w.]*)`")


def test_docstring_cross_references_resolve() -> None:
    """Every ``:mod:``/``:func:``/… reference to ``ut3_gym.…`` in the package names a module
    under its own name (not a moved module's alias) and an attribute it has."""
    import importlib

    bad = []
    for path in sorted((ROOT / "ut3_gym").rglob("*.py")):
        for name in sorted(set(_XREF.findall(path.read_text()))):
            parts, obj, i = name.split("."), None, 0
            for i in range(len(parts), 0, -1):
                try:
                    obj = importlib.import_module(".".join(parts[:i]))
                except ImportError:
                    continue
                break
            ok = obj is not None and obj.__name__ == ".".join(parts[:i])
            for attr in parts[i:]:
                ok = ok and hasattr(obj, attr)
                obj = getattr(obj, attr, None)
            if not ok:
                bad.append(f"{path.relative_to(ROOT)}: {name}")
    assert not bad, bad
