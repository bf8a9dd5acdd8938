"""The study report: figures, a self-contained HTML page, and that a real browser renders it."""

from __future__ import annotations

import base64
import copy
import functools
import importlib.util
import io
import json
import re
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pytest
from helpers import STUDY12_SAMPLES
from matplotlib import image
from matplotlib.colors import to_hex
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Rectangle

from zpm.report import study_figures as sf
from zpm.report import study_html as sh
from zpm.study import StudyResult

SAMPLES = STUDY12_SAMPLES
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
SINGLE_GROUPS = ("attitude", "rate", "momentum", "inertia05", "inertia10", "bias")
_SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "check_html_in_browser.py"


@pytest.fixture(scope="module")
def study_run(study12: StudyResult) -> StudyResult:
    """The session's small study (tests/conftest.py): SAMPLES per campaign, open, NOC, MPC."""
    return study12


@pytest.fixture(scope="module")
def study(study_run: StudyResult) -> dict[str, Any]:
    data: dict[str, Any] = json.loads((study_run.out_dir / "study.json").read_text())
    return data


@pytest.fixture(scope="module")
def report(
    study_run: StudyResult, study: dict[str, Any], tmp_path_factory: pytest.TempPathFactory
) -> Path:
    out = tmp_path_factory.mktemp("report") / "report.html"  # the study itself is shared
    return sh.write_study_report(study, study_run.columns, out)


@pytest.fixture(scope="module")
def page(report: Path) -> str:
    return report.read_text(encoding="utf-8")


def _xy(line: Line2D, axis: int) -> np.ndarray:
    return np.asarray(line.get_xdata() if axis == 0 else line.get_ydata(), dtype=float)


def _img_sources(page: str) -> list[str]:
    return re.findall(r"<img\b[^>]*\bsrc=\"([^\"]*)\"", page)


@functools.cache
def _browser() -> ModuleType:
    spec = importlib.util.spec_from_file_location("check_html_in_browser", _SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses resolve their module while being defined
    spec.loader.exec_module(module)
    return module


# ---------------------------------------------------------------------------
# figures


def test_study_figures_cover_every_factor_and_the_window(
    study: dict[str, Any], study_run: StudyResult
) -> None:
    figs = sf.study_figures(study, study_run.columns)
    expected = [f"peak-{g}" for g in SINGLE_GROUPS] + ["window", "failures"]
    assert list(figs) == expected
    assert all(isinstance(f, Figure) for f in figs.values())
    for group in SINGLE_GROUPS:
        fig = figs[f"peak-{group}"]
        (ax,) = fig.axes
        assert ax.get_ylabel() == "peak |h| (% of h_sat)"
        assert "iss-12a1-yaw90" in fig.get_suptitle()
        # one vertical tolerance line per mode, in that mode's colour, at study.json's value
        spec = sf.axis_spec(study, study["campaigns"][f"{group}-open"]["factor"])
        # axvline/axhline: two points spanning the axes, [0, 1] in axes coordinates
        verticals = [ln for ln in ax.get_lines() if _xy(ln, 1).tolist() == [0.0, 1.0]]
        xs = sorted(float(_xy(ln, 0)[0]) for ln in verticals)
        want = sorted(
            spec.scale * study["campaigns"][f"{group}-{m}"]["tolerance_limit"][spec.column]["value"]
            for m in ("open", "noc", "mpc")
        )
        assert np.allclose(xs, want)
        colours = {to_hex(str(ln.get_color())) for ln in verticals}
        assert colours == {to_hex(c) for c in ("tab:blue", "tab:orange", "tab:green")}
        # 100 % and h_max lines
        horizontals = {
            round(float(_xy(ln, 1)[0]), 6)
            for ln in ax.get_lines()
            if _xy(ln, 0).tolist() == [0.0, 1.0]
        }
        assert {100.0, round(100.0 * 10000.0 / 14400.0, 6)} <= horizontals
    units = {
        "attitude": "(deg)",
        "rate": "(mdeg/s)",
        "momentum": "(ft·lbf·s)",
        "inertia05": "(%)",
        "inertia10": "(%)",
        "bias": "(ft·lbf)",
    }
    for group, unit in units.items():
        assert figs[f"peak-{group}"].axes[0].get_xlabel().endswith(unit)
    window = figs["window"]
    assert len(window.axes) == 3  # one panel per mode, shared axes
    assert window.axes[0].get_shared_x_axes().joined(window.axes[0], window.axes[2])
    titles = [ax.get_title() for ax in window.axes]
    assert [t.split(" — ")[0] for t in titles] == ["open loop", "NOC", "MPC"]
    for ax, mode in zip(window.axes, ("open", "noc", "mpc"), strict=True):
        w = study["campaigns"][f"window-{mode}"]["window"]
        boxes = [
            p
            for p in ax.patches
            if isinstance(p, Rectangle) and str(p.get_label()).startswith("window ")
        ]
        assert len(boxes) == 1 and boxes[0].get_xy() == (0.0, 0.0)  # drawn from the origin
        assert np.isclose(boxes[0].get_width(), w["attitude_deg"])
        assert np.isclose(boxes[0].get_height(), w["rate_mdeg_s"])


def test_window_note_and_partial_modes(study: dict[str, Any], study_run: StudyResult) -> None:
    touched = copy.deepcopy(study)
    touched["campaigns"]["window-noc"]["window"]["touches_range"] = True
    fig = sf.plot_window_maps(touched, study_run.columns)
    texts = [t.get_text() for ax in fig.axes for t in ax.texts]
    assert sum("touches the sampled range" in t for t in texts) == 1
    # a study flown with two modes only
    two = copy.deepcopy(study)
    two["campaigns"] = {k: v for k, v in two["campaigns"].items() if not k.endswith("-mpc")}
    two["settings"]["modes"] = ["open", "noc"]
    figs = sf.study_figures(two, study_run.columns)
    assert len(figs["window"].axes) == 2
    pngs = sf.study_figure_pngs(two, {})  # no columns: the numbers of study.json only
    assert all(png.startswith(PNG_SIGNATURE) for png in pngs.values())


def test_save_study_figures_writes_pngs(
    study: dict[str, Any], study_run: StudyResult, tmp_path: Path
) -> None:
    paths = sf.save_study_figures(study, study_run.columns, tmp_path)
    assert set(paths) == set(sf.study_figures(study, study_run.columns))
    for path in paths.values():
        assert path.read_bytes().startswith(PNG_SIGNATURE)
    assert not list(tmp_path.glob(".*.tmp"))


# ---------------------------------------------------------------------------
# the HTML page


def test_report_is_self_contained(report: Path, page: str, study: dict[str, Any]) -> None:
    assert report.exists() and report.stat().st_size > 10_000
    assert not list(report.parent.glob(".report.html.*"))  # atomic: no temporary left behind
    # no external resource: nothing fetched over the network, no script, no style sheet link
    assert not re.search(r"""(src|href)\s*=\s*["']?\s*(https?:)?//""", page, re.I)
    assert not re.search(r"url\(\s*['\"]?(https?:)?//", page, re.I)
    assert "<script" not in page.lower() and "<link" not in page.lower()
    assert "<iframe" not in page.lower() and "@import" not in page
    sources = _img_sources(page)
    assert len(sources) == len(sf.study_figures(study, {})) == 8
    for src in sources:
        assert src.startswith("data:image/png;base64,")
        png = base64.b64decode(src.split(",", 1)[1], validate=True)
        assert png.startswith(PNG_SIGNATURE)
        pixels = image.imread(io.BytesIO(png), format="png")
        assert pixels.ndim == 3 and pixels.shape[0] > 200 and pixels.shape[1] > 400
        assert (pixels[..., :3] < 0.9).any()  # something is drawn


def test_report_has_a_row_for_every_campaign(page: str, study: dict[str, Any]) -> None:
    assert len(study["campaigns"]) == 21
    for key, summary in study["campaigns"].items():
        row = re.search(rf'<tr id="campaign-{re.escape(key)}"[^>]*>(.*?)</tr>', page, re.S)
        assert row is not None, key
        assert f'<td class="num fail">{summary["failures"]}</td>' in row.group(1)
    for group in ("attitude", "rate", "momentum", "window", "inertia05", "inertia10", "bias"):
        assert f'<tr data-group="{group}">' in page
    # the summary table states units, unbounded limits and windows as such
    for unit in ("deg", "mdeg/s", "ft·lbf·s", "ft·lbf", "%"):
        assert unit in page
    unbounded = [
        (k, s)
        for k, s in study["campaigns"].items()
        if s["factor"] != "window" and not next(iter(s["tolerance_limit"].values()))["bounded"]
    ]
    if unbounded:
        assert "not bounded (≥ " in page


def test_report_marks_not_bounded_and_touching_windows(
    study: dict[str, Any], study_run: StudyResult
) -> None:
    edited = copy.deepcopy(study)
    edited["campaigns"]["attitude-open"]["tolerance_limit"]["attitude_deg"] = {
        "value": 4.5,
        "bounded": False,
    }
    edited["campaigns"]["window-mpc"]["window"]["touches_range"] = True
    for s in edited["campaigns"].values():
        if s["factor"] == "window" and s is not edited["campaigns"]["window-mpc"]:
            s["window"]["touches_range"] = False
    html = sh.render_study_report(edited, study_run.columns, pngs={})
    row = re.search(r'<tr id="campaign-attitude-open"[^>]*>(.*?)</tr>', html, re.S)
    assert row is not None and "not bounded (≥ 4.5 deg)" in row.group(1)
    touching = re.search(r'<tr id="campaign-window-mpc"[^>]*>(.*?)</tr>', html, re.S)
    assert touching is not None and "touches sampled range" in touching.group(1)
    other = re.search(r'<tr id="campaign-window-noc"[^>]*>(.*?)</tr>', html, re.S)
    assert other is not None and "touches sampled range" not in other.group(1)


def test_report_says_how_to_reproduce_and_with_what(page: str, study: dict[str, Any]) -> None:
    command = (
        f"zpm study iss-12a1-yaw90 --samples {SAMPLES} --window-samples {SAMPLES} --seed 0 "
        "--modes open,noc,mpc --reopt-samples 25 --update-interval 1000.0"
    )
    assert sh.reproduce_command(study) == command
    assert command in page
    for package, version in study["software"].items():
        assert re.search(
            rf'<tr data-package="{re.escape(package)}"><th>[^<]*</th><td><code>'
            rf"{re.escape(version)}</code>",
            page,
        ), package
    assert f"Wall time {study['wall_time_s']:.1f} s" in page
    assert "seed (every campaign and mode)</th><td>0</td>" in page


def test_reproduce_command_uses_a_scenario_file_and_the_window_samples() -> None:
    study = {
        "scenario": "custom",
        "settings": {
            "scenario_source": "my scenarios/custom.toml",
            "samples": 250,
            "window_samples": 400,
            "seed": 7,
        },
    }
    # settings a study.json does not record are written as they were then: no cap on
    # re-optimisation (--full), today's defaults otherwise
    assert sh.reproduce_command(study) == (
        "zpm study 'my scenarios/custom.toml' --samples 250 --window-samples 400 --seed 7 "
        "--modes open,noc,mpc,bounded,reopt,scp,noc-thesis,mpc-thesis --full "
        "--update-interval 1000.0"
    )
    study["settings"].update({"modes": ["open", "bounded"], "reopt_samples": None})
    study["settings"]["update_interval_s"] = None  # one update at t0
    assert sh.reproduce_command(study).endswith(
        "--seed 7 --modes open,bounded --full --update-interval initial"
    )


def test_what_this_shows_follows_the_numbers(study: dict[str, Any], study_run: StudyResult) -> None:
    text = sh.what_this_shows(study, study_run.columns)
    joined = " ".join(text)
    w = {m: study["campaigns"][f"window-{m}"]["window"] for m in ("open", "noc", "mpc")}
    if w["open"]["attitude_deg"] > 0 and w["open"]["rate_mdeg_s"] > 0:
        ratio = w["noc"]["attitude_deg"] / w["open"]["attitude_deg"]
        assert f"NOC's window is {ratio:.2f}× open loop's in attitude" in joined
    # model errors: help or hurt, whichever the numbers say
    edited = copy.deepcopy(study)
    edited["campaigns"]["inertia05-open"]["failures"] = 9
    edited["campaigns"]["inertia05-noc"]["failures"] = 2
    edited["campaigns"]["inertia05-mpc"]["failures"] = 3
    edited["campaigns"]["bias-open"]["failures"] = 0
    edited["campaigns"]["bias-noc"]["failures"] = 4
    edited["campaigns"]["bias-mpc"]["failures"] = 5
    lines = sh.what_this_shows(edited, study_run.columns)
    inertia = next(t for t in lines if "plant inertia ±5 %" in t)
    bias = next(t for t in lines if "constant bias torque" in t)
    assert "corrections help" in inertia and "(2, 3 vs 9)" in inertia
    assert "corrections hurt" in bias and "(4, 5 vs 0)" in bias
    assert "re-target" in bias and "re-target" not in inertia
    edited["campaigns"]["bias-noc"]["failures"] = 0
    edited["campaigns"]["bias-mpc"]["failures"] = 0
    bias = next(t for t in sh.what_this_shows(edited, {}) if "constant bias torque" in t)
    assert "no difference" in bias
    assert f"{SAMPLES} samples per campaign" in joined  # the small-sample caveat


def test_load_study_reads_the_study_directory(study_run: StudyResult, tmp_path: Path) -> None:
    study, columns = sh.load_study(study_run.out_dir)
    assert set(columns) == set(study["campaigns"])
    for key in ("attitude-open", "window-mpc", "bias-noc"):
        for name in ("attitude_deg", "rate_mdeg_s", "peak_momentum_pct", "saturated"):
            assert np.allclose(columns[key][name], study_run.columns[key][name], equal_nan=True)
    out = sh.write_study_dir_report(study_run.out_dir, tmp_path / "from-dir.html")
    assert len(_img_sources(out.read_text(encoding="utf-8"))) == 8


def test_combined_index_links_the_reports(tmp_path: Path) -> None:
    reports = [("iss-12a1-yaw90", "iss-12a1/report.html"), ("a <b> & c", "x y/report.html")]
    out = sh.write_combined_index(
        reports, tmp_path / "index.html", summaries={"iss-12a1-yaw90": "window 1.2× wider"}
    )
    html = out.read_text(encoding="utf-8")
    assert '<a href="iss-12a1/report.html">iss-12a1-yaw90</a>' in html
    assert '<a href="x%20y/report.html">a &lt;b&gt; &amp; c</a>' in html
    assert "window 1.2× wider" in html and "<script" not in html
    assert not list(tmp_path.glob(".*.tmp"))


# ---------------------------------------------------------------------------
# a real browser


@pytest.fixture(scope="module")
def chromium() -> str:
    browser = _browser()
    try:
        path: str = browser.find_chromium()
    except browser.ChromiumMissing as err:
        pytest.fail(f"the browser test needs Chromium: {err}", pytrace=False)
    return path


@pytest.fixture
def no_leftover_chromium() -> Iterator[None]:
    yield
    # run_chromium kills each run's process group; nothing of it may remain
    import subprocess

    left = subprocess.run(["pgrep", "-f", "zpm-report-browser"], capture_output=True, text=True)
    assert left.stdout.strip() == "", f"chromium processes left running: {left.stdout}"


def test_report_renders_in_headless_chromium(
    report: Path,
    page: str,
    chromium: str,
    tmp_path: Path,
    no_leftover_chromium: None,
) -> None:
    browser = _browser()
    work = tmp_path / "zpm-report-browser"  # a marker in every chromium command line
    figures = len(_img_sources(page))
    started = time.perf_counter()
    probe = browser.probe_images(report, work, chromium=chromium, timeout=60.0)
    assert probe.images == figures == 8
    assert probe.loaded == figures, f"{probe.loaded}/{figures} figures decoded in Chromium"
    assert (work / "probed.html").exists() and "data-loaded" not in page  # the report untouched
    shot = work / "screenshot.png"
    browser.screenshot(report, shot, work, height=probe.height, chromium=chromium, timeout=60.0)
    assert shot.read_bytes().startswith(PNG_SIGNATURE)
    stats = browser.pixel_stats(shot)
    assert stats.width == 1280 and stats.height > 2000
    assert stats.non_white > 0.01, "the screenshot is blank"
    assert stats.coloured > 0.001, "no coloured pixels: the figures did not paint"
    assert time.perf_counter() - started < 120.0
