"""``--nominal DIR`` for ``zpm campaign`` and ``zpm study``: a solved nominal, verified on
load, and one open-loop baseline (the nominal the guided modes fly)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from zpm import cli
from zpm.nominal import Solution


def _campaign(out: Path, *extra: str) -> list[str]:
    return [
        "campaign", "iss-12a1-yaw90", "--factor", "attitude", "--samples", "3",
        "--out", str(out), *extra,
    ]  # fmt: skip


def test_a_campaign_flies_the_given_nominal_and_names_it(
    nominal12_s: Solution, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "nominal.json"
    nominal12_s.save(path)
    assert cli.run(_campaign(tmp_path / "open", "--nominal", str(path))) == 0
    assert cli.run(_campaign(tmp_path / "noc", "--nominal", str(path), "--guidance", "noc")) == 0
    out = capsys.readouterr().out
    assert "slack nominal" in out
    for mode in ("open", "noc"):
        summary = json.loads((tmp_path / mode / "campaign.json").read_text())
        assert summary["nominal"]["formulation"] == "slack", mode
        assert summary["nominal"]["order"] == nominal12_s.order


def test_open_loop_campaigns_default_to_the_guided_modes_nominal(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.run(_campaign(tmp_path / "open")) == 0
    capsys.readouterr()
    summary = json.loads((tmp_path / "open" / "campaign.json").read_text())
    assert summary["nominal"]["formulation"] == "slack"


def test_a_wrong_nominal_is_refused_before_any_work(
    nominal12_z: Solution, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "nominal.json"
    nominal12_z.save(path)
    out = tmp_path / "camp"
    assert cli.run(_campaign(out, "--nominal", str(path), "--guidance", "noc")) == 2
    assert "needs a formulation-slack nominal" in capsys.readouterr().err
    assert not out.exists()
    study = tmp_path / "study"
    argv = ["study", "iss-12a1-yaw90", "--samples", "2", "--modes", "open,noc"]
    assert cli.run([*argv, "--nominal", str(path), "--out", str(study)]) == 2
    assert "correct a formulation-slack nominal" in capsys.readouterr().err
    assert not study.exists()
    assert cli.run([*argv, "--nominal", str(tmp_path / "none"), "--out", str(study)]) == 2
    assert not study.exists()
