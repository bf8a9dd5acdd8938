"""The README introduces: it is short, its mode table is zpm's, its figure and links exist.

Its code blocks are run by tests/test_docs.py (the Python example with a check of
what the README says it prints).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from zpm import modes, scenario

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = [README, *sorted((ROOT / "docs").rglob("*.md"))]
# [text](target) outside code spans; images too
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")


def _prose(path: Path) -> str:
    """The file without its fenced code blocks."""
    return re.sub(r"^```.*?^```", "", path.read_text(encoding="utf-8"), flags=re.M | re.S)


def test_the_readme_is_an_introduction() -> None:
    lines = README.read_text(encoding="utf-8").splitlines()
    assert len(lines) <= 150, f"README.md has {len(lines)} lines; the reference goes to docs/"
    assert lines[2:6] == [
        "```sh",
        "make demo   # creates .venv, installs zpm, solves and flies both built-in ISS "
        "maneuvers, prints where the report is",
        "make test   # same bootstrap, then runs the test suite",
        "```",
    ]


def test_the_mode_table_lists_every_guidance_mode_with_its_label() -> None:
    text = README.read_text(encoding="utf-8")
    table = text.split("## Guidance modes", 1)[1].split("\n## ", 1)[0]
    rows = [r for r in table.splitlines() if r.startswith("| `")]
    cells = [[c.strip() for c in r.strip("|").split("|")] for r in rows]
    assert all(len(c) == 3 for c in cells), "a '|' inside a cell splits the row"
    fix = "README.md 'Guidance modes': one row per zpm.modes mode, in its order, with its label"
    assert [c[0].strip("`") for c in cells] == list(modes.GUIDANCE), fix
    assert [c[1] for c in cells] == [modes.LABELS[m] for m in modes.GUIDANCE], fix


def test_the_readme_figure_is_one_the_demo_writes(tmp_path: Path) -> None:
    """The README shows the demo's real-time figure: the path ``make demo`` writes it to."""
    from zpm.demo import demo_plan
    from zpm.report.guidance import GUIDANCE_FIGURES

    images = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", _prose(README))
    assert images == ["zpm-out/iss-12a1-yaw90-realtime/guidance-momentum.png"]
    plan = demo_plan(tmp_path / "zpm-out", [scenario.load("iss-12a1-yaw90")])
    (image,) = images
    assert tmp_path / image == plan.realtime_dir / GUIDANCE_FIGURES["guided_momentum"]


@pytest.mark.parametrize("path", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(path: Path) -> None:
    """Every relative link of README.md and docs/ names a file or directory of the repo
    (the README's figure is written by the demo, tested above)."""
    missing = []
    for target in LINK.findall(_prose(path)):
        if re.match(r"[a-z]+:", target) or target.startswith("#") or target.startswith("zpm-out/"):
            continue
        if not (path.parent / target.split("#", 1)[0]).exists():
            missing.append(target)
    assert not missing, f"{path.relative_to(ROOT)}: links to nothing: {missing}"
