"""Repository contracts: the README's set-up commands and CI agree; the module map (in
CONTRIBUTING.md) names existing places."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    setup = text.split("## Set-up", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```bash\n(.+?)\n```", setup)


def test_readme_has_exactly_two_setup_commands_installing_cpu_torch_first() -> None:
    commands = _readme_commands()
    assert len(commands) == 2
    for c in commands:
        assert c.startswith("pip install torch==2.13.0 && ")


def test_ci_runs_exactly_the_readme_test_command() -> None:
    test_command = _readme_commands()[1]
    ci = (ROOT / ".ci" / "run").read_text().strip().splitlines()
    assert ci[-1] == test_command
    assert "pytest" in test_command and "ruff check" in test_command


def test_package_layout_names_existing_places() -> None:
    """Every file and folder CONTRIBUTING's layout table names exists, and every subpackage of
    ut3_gym is in the table."""
    text = (ROOT / "CONTRIBUTING.md").read_text()
    table = text.split("## Package layout", 1)[1].split("\n## ", 1)[0]
    named = set()
    for row in re.findall(r"^\| \d+ \| (.+?) \|", table, flags=re.M):
        for place in re.findall(r"`([^`]+)`", row):
            path = ROOT / "ut3_gym" / place.split(" ")[0]
            assert path.exists(), place
            named.add(place.rstrip("/").split("/")[0])
    packages = {p.name for p in (ROOT / "ut3_gym").iterdir() if (p / "__init__.py").is_file()}
    assert packages <= named, packages - named
