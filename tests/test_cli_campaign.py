"""End-to-end tests of ``zpm campaign``: one campaign run as a user runs it (a subprocess),
the rules of arguments and outputs in this process (``helpers.zpm_here``).

Small campaigns on 12A.1 (60 samples, one chunk: well under a second of
flying each); argument errors are caught before the nominal is solved, and
every error is one ``zpm: error: ...`` line with exit status 2.
"""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import pytest
from helpers import ISS12, assert_one_line_error, assert_png, no_temp_files, zpm, zpm_here

SAMPLES = 60
SUMMARY_KEYS = {
    "scenario",
    "factor",
    "samples",
    "seed",
    "failures",
    "failure_fraction",
    "tolerance_limit",
    "wall_time_s",
    "ranges",
    "range_units",
    "units",
    "guidance",
    "nominal",
    "h_sat",
    "h_max",
    "chunks_computed",
    "chunks_reused",
    "files",
}


def campaign(*args: str | Path, cwd: Path) -> tuple[int, str, str]:
    """``zpm campaign iss-12a1-yaw90 ARGS`` in this process (the rules are the library's)."""
    proc = zpm_here("campaign", ISS12, *args, cwd=cwd)
    return proc.returncode, proc.stdout, proc.stderr


@pytest.fixture(scope="module")
def attitude_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """``zpm campaign iss-12a1-yaw90 --factor attitude --samples 60 --out DIR``: (DIR, stdout),
    run as a user runs it (a subprocess)."""
    root = tmp_path_factory.mktemp("campaign")
    out = root / "attitude"
    proc = zpm("campaign", ISS12, "--factor", "attitude", "--samples", str(SAMPLES), "--out", out,
               cwd=root)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    return out, proc.stdout


def copy_of(run: tuple[Path, str], tmp_path: Path) -> Path:
    out = tmp_path / "copy"
    shutil.copytree(run[0], out)
    return out


# ---------------------------------------------------------------------------
# results


def test_campaign_writes_summary_samples_and_figure(attitude_run: tuple[Path, str]) -> None:
    out, stdout = attitude_run
    lines = stdout.strip().splitlines()
    assert lines[-1] == f"Campaign: {out / 'campaign.json'}"
    paragraph = " ".join(lines[:-1])
    for text in ("attitude campaign", f"of {SAMPLES} samples failed", "failure fraction"):
        assert text in paragraph
    assert "Tolerance limit:" in paragraph and " deg " in paragraph and "Wall time" in paragraph

    data = json.loads((out / "campaign.json").read_text())
    assert SUMMARY_KEYS <= set(data)
    assert data["factor"] == "attitude" and data["samples"] == SAMPLES and data["seed"] == 0
    assert data["ranges"] == {"attitude_deg": 4.0} and data["range_units"] == {
        "attitude_deg": "deg"
    }
    assert data["guidance"] == "open" and data["guidance_label"] == "open loop"
    assert data["nominal"]["formulation"] == "slack"  # the nominal the guided modes fly
    assert "window" not in data
    limit = data["tolerance_limit"]["attitude_deg"]
    assert limit["unit"] == "deg" and isinstance(limit["bounded"], bool)
    assert data["failures"] > 0 and limit["bounded"]  # ±4° saturates some 12A.1 flights
    assert data["failure_fraction"] == pytest.approx(data["failures"] / SAMPLES)
    assert f"{limit['value']:.3g} deg" in paragraph
    assert data["units"]["peak_momentum_pct"] == "% of h_sat"
    assert data["h_max_pct"] == pytest.approx(100.0 * data["h_max"] / data["h_sat"])
    assert data["files"]["figures"] == {"peak_momentum": "peak-momentum.png"}

    with (out / "samples.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == SAMPLES
    assert [int(r["index"]) for r in rows] == list(range(SAMPLES))
    assert sum(int(r["saturated"]) for r in rows) == data["failures"]
    assert_png(out / "peak-momentum.png")
    assert not (out / "window.png").exists()
    assert (out / "store" / "manifest.json").is_file()
    assert no_temp_files(out)


def test_window_campaign_writes_the_map_and_the_window(tmp_path: Path) -> None:
    out = tmp_path / "window"
    code, stdout, stderr = campaign(
        "--factor", "window", "--samples", str(SAMPLES), "--seed", "3", "--out", out,
        "--range", "attitude_deg=3", "--range", "rate_mdeg_s=6", cwd=tmp_path,
    )  # fmt: skip
    assert code == 0, stderr
    data = json.loads((out / "campaign.json").read_text())
    window = data["window"]
    for key in ("attitude_deg", "rate_mdeg_s", "area", "touches_range", "units"):
        assert key in window
    assert window["units"]["attitude_deg"] == "deg" and window["units"]["rate_mdeg_s"] == "mdeg/s"
    assert data["ranges"] == {"attitude_deg": 3.0, "rate_mdeg_s": 6.0}
    assert data["seed"] == 3
    assert data["files"]["figures"] == {"window": "window.png"}
    assert_png(out / "window.png")
    assert not (out / "peak-momentum.png").exists()
    paragraph = " ".join(stdout.split())
    assert f"Uncertainty window: {window['attitude_deg']:#.3g} deg × " in paragraph
    assert ("touches the sampled range" in paragraph) == window["touches_range"]


def test_resume_of_a_finished_campaign_recomputes_nothing(
    attitude_run: tuple[Path, str], tmp_path: Path
) -> None:
    out = copy_of(attitude_run, tmp_path)
    before = (out / "samples.csv").read_bytes()
    code, stdout, stderr = campaign(
        "--factor", "attitude", "--samples", str(SAMPLES), "--out", out, "--resume", cwd=tmp_path
    )
    assert code == 0, stderr
    data = json.loads((out / "campaign.json").read_text())
    assert data["chunks_computed"] == 0 and data["chunks_reused"] >= 1
    assert "0 chunks computed" in stdout
    assert (out / "samples.csv").read_bytes() == before
    assert_png(out / "peak-momentum.png")


def test_existing_store_is_refused_without_resume_or_force(
    attitude_run: tuple[Path, str], tmp_path: Path
) -> None:
    out, _ = attitude_run
    before = (out / "campaign.json").read_bytes()
    proc = zpm_here("campaign", ISS12, "--factor", "attitude", "--out", out, cwd=tmp_path)
    line = assert_one_line_error(proc, 2)
    assert "--resume" in line and "--force" in line
    assert "solving" not in proc.stderr  # refused before any work
    assert (out / "campaign.json").read_bytes() == before


def test_force_replaces_the_previous_campaign(
    attitude_run: tuple[Path, str], tmp_path: Path
) -> None:
    out = copy_of(attitude_run, tmp_path)
    (out / "notes.txt").write_text("mine")
    code, _, stderr = campaign(
        "--factor", "window", "--samples", "50", "--seed", "1", "--out", out, "--force",
        cwd=tmp_path,
    )  # fmt: skip
    assert code == 0, stderr
    data = json.loads((out / "campaign.json").read_text())
    assert data["factor"] == "window" and data["seed"] == 1 and data["chunks_reused"] == 0
    with (out / "samples.csv").open() as fh:
        assert sum(1 for _ in fh) == 1 + 50
    assert not (out / "peak-momentum.png").exists()  # the old campaign's figure is gone
    assert_png(out / "window.png")
    assert (out / "notes.txt").read_text() == "mine"  # --force touches only campaign files
    assert sorted(p.name for p in out.iterdir()) == [
        "campaign.json", "notes.txt", "samples.csv", "store", "window.png",
    ]  # fmt: skip


def test_force_keeps_a_store_with_foreign_files(
    attitude_run: tuple[Path, str], tmp_path: Path
) -> None:
    out = copy_of(attitude_run, tmp_path)
    (out / "store" / "mine.txt").write_text("mine")
    proc = zpm_here(
        "campaign", ISS12, "--factor", "attitude", "--out", out, "--force", cwd=tmp_path
    )
    line = assert_one_line_error(proc, 2)
    assert "mine.txt" in line and "solving" not in proc.stderr
    assert (out / "store" / "mine.txt").is_file() and (out / "campaign.json").is_file()


def test_unreachable_scheduler_exits_2_and_force_keeps_the_old_results(
    attitude_run: tuple[Path, str], tmp_path: Path
) -> None:
    args = ["--factor", "attitude", "--samples", "10", "--executor", "dask"]
    args += ["--scheduler", "tcp://127.0.0.1:1", "--connect-timeout", "1"]
    # the refusal and what it leaves are the library's rules: in this process (two fresh
    # processes, each importing Dask, cost 5 s of the 7 s this test took)
    fresh = tmp_path / "fresh"
    proc = zpm_here("campaign", ISS12, *args, "--out", fresh, cwd=tmp_path)
    line = assert_one_line_error(proc, 2)
    assert "scheduler: cannot reach tcp://127.0.0.1:1" in line
    assert not fresh.exists()  # nothing written

    out = copy_of(attitude_run, tmp_path)
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    proc = zpm_here("campaign", ISS12, *args, "--out", out, "--force", cwd=tmp_path)
    assert_one_line_error(proc, 2)
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before
    assert (out / "store" / "manifest.json").is_file()
    assert not [p for p in out.iterdir() if p.name.startswith(".")]


# ---------------------------------------------------------------------------
# argument errors: before the nominal is solved, nothing written


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--factor", "attitude", "--samples", "0"], "samples: must be an integer from 1"),
        (["--factor", "attitude", "--range", "attitude_deg=-1"], "positive finite half-width"),
        (["--factor", "attitude", "--range", "rate_mdeg_s=3"], "does not apply to factor"),
        (["--factor", "rate", "--range", "rate_mdeg_s"], "KEY=VALUE"),
        (["--factor", "rate", "--range", "rate_mdeg_s=fast"], "expected a number"),
        (["--factor", "spin"], "'spin' is not one of"),
        ([], "Missing option '--factor'"),
        (["--factor", "attitude", "--scheduler", "tcp://h:8786"], "only the dask executor"),
        (["--factor", "attitude", "--resume", "--force"], "pass only one"),
        (["--factor", "attitude", "--workers", "0"], "--workers"),
        (["--factor", "attitude", "--command-interval", "7000"], "command_interval: must be in"),
    ],
)
def test_bad_arguments_exit_2_with_one_line(tmp_path: Path, args: list[str], expected: str) -> None:
    proc = zpm_here("campaign", ISS12, *args, "--out", tmp_path / "c", cwd=tmp_path)
    line = assert_one_line_error(proc, 2)
    assert expected in line, line
    assert "solving" not in proc.stderr
    assert not (tmp_path / "c").exists()


def test_help_gives_factors_range_keys_and_units(tmp_path: Path) -> None:
    proc = zpm_here("campaign", "--help", cwd=tmp_path)  # click's text: the same in-process
    assert proc.returncode == 0
    text = " ".join(proc.stdout.split())
    for word in ("attitude_deg", "rate_mdeg_s", "inertia_frac", "bias_torque", "mdeg/s", "deg"):
        assert word in text
    for option in ("--samples", "--seed", "--executor", "--scheduler", "--resume", "--force"):
        assert option in text
    assert "window.png" in text and "peak-momentum.png" in text
