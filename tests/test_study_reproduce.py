"""The study report's "how to reproduce" command, run as printed, re-creates the study's
settings (issue 18: the settings declared once in zpm.options drive the command)."""

from __future__ import annotations

import html
import json
import re
import shlex
import shutil
from pathlib import Path

import pytest

from zpm import cli
from zpm.nominal import Solution


def _settings(out: Path) -> dict[str, object]:
    data = json.loads((out / "study.json").read_text())
    settings: dict[str, object] = data["settings"]
    return settings


def test_the_printed_command_recreates_the_settings(
    nominal12_s: Solution, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    nominal = tmp_path / "nominal.json"
    nominal12_s.save(nominal)
    first = tmp_path / "first"
    argv = [
        "study", "iss-12a1-yaw90", "--samples", "2", "--window-samples", "3", "--seed", "3",
        "--modes", "open,noc", "--update-interval", "2000", "--reopt-samples", "1",
        "--nominal", str(nominal), "--out", str(first),
    ]  # fmt: skip
    assert cli.run(argv) == 0
    page = (first / "report.html").read_text(encoding="utf-8")
    shown = re.search(r'<pre id="command"><code>(.*?)</code></pre>', page, re.S)
    assert shown is not None
    command = html.unescape(shown.group(1))
    assert "--update-interval 2000.0" in command and "--modes open,noc" in command
    # Run as printed on a copy of the first study, resumed: every campaign store checks
    # its seed, counts, guidance and update interval against the command's (a mismatch
    # is refused or recomputed), and study.json is written afresh from the command's
    # settings; flying the 14 campaigns a second time would add nothing but minutes.
    second = tmp_path / "second"
    shutil.copytree(first, second)
    words = shlex.split(command)
    assert words[:2] == ["zpm", "study"]
    argv2 = [*words[1:], "--nominal", str(nominal), "--out", str(second), "--resume"]
    assert cli.run(argv2) == 0
    capsys.readouterr()
    assert _settings(second) == _settings(first)
    campaigns = json.loads((second / "study.json").read_text())["campaigns"]
    assert all(c["chunks_computed"] == 0 for c in campaigns.values())  # the same campaigns
    assert _settings(first)["update_interval_s"] == 2000.0
    assert _settings(first)["modes"] == ["open", "noc"]
    # the campaigns name the nominal they flew, open loop included
    data = json.loads((second / "study.json").read_text())
    assert {c["nominal"]["formulation"] for c in data["campaigns"].values()} == {"slack"}
