"""The corrected robustness study as one self-contained HTML page (method.md §8; :mod:`zpm.study`).

:func:`write_study_report` turns a study (``study.json`` and the per-sample
columns of its campaigns) into a single HTML file a reviewer can open
anywhere, mail or archive: figures are embedded as base64 PNG ``data:``
URIs, the style sheet is inline, there is no script and no external
resource.  The page holds

* the scenario and its nominal maneuver (formulation, order, cost, peak
  momentum against h_max and h_sat);
* a summary table of tolerance limits and uncertainty windows by factor and
  guidance mode, with units, and one row per campaign with its failures;
* the figures of :mod:`zpm.report.study_figures` with captions;
* "what this shows": sentences generated from the numbers (window widths
  open loop vs NOC vs MPC, whether corrections help or hurt under model
  errors — whichever the numbers say);
* the settings and seed that reproduce the study, the ``zpm study`` command
  line, the software versions and the wall time.

:func:`write_combined_index` writes an index page linking several study
reports (the demo).  Every file is written atomically.
"""

from __future__ import annotations

import base64
import csv
import json
import math
import os
import shlex
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any
from urllib.parse import quote

import numpy as np
from numpy.typing import ArrayLike, NDArray

from zpm.files import atomic_write_text
from zpm.modes import REGISTRY
from zpm.options import StudySettings, study_command
from zpm.report import study_figures as sf
from zpm.report.noise_html import noise_html
from zpm.report.oracle_html import oracle_html
from zpm.report.study_text import (
    _e,
    _factor,
    _failures_text,
    _limit_entry,
    _limit_html,
    _mode_label,
    _num,
    _range_text,
    _units,
    _window_html,
    headline,
    what_this_shows,
)

__all__ = [
    "REPORT_NAME",
    "STUDY_JSON",
    "figure_captions",
    "headline",
    "load_study",
    "render_study_report",
    "reproduce_command",
    "what_this_shows",
    "write_combined_index",
    "write_study_dir_report",
    "write_study_report",
]

#: default file name of the report inside a study directory
REPORT_NAME = "report.html"
#: the study's result file, written by :func:`zpm.study.run_study`
STUDY_JSON = "study.json"
_SAMPLES_CSV = "samples.csv"

Columns = Mapping[str, Mapping[str, ArrayLike]]

_CSS = """
:root { color-scheme: light; }
body { font: 15px/1.5 system-ui, -apple-system, "Segoe UI", Roboto, "DejaVu Sans", sans-serif;
  color: #1b1f24; background: #fff; max-width: 1180px; margin: 0 auto; padding: 1.5rem 2rem 3rem; }
h1 { font-size: 1.7rem; margin-bottom: .2rem; }
h2 { font-size: 1.3rem; margin-top: 2.2rem; border-bottom: 1px solid #d0d7de;
  padding-bottom: .2rem; }
h3 { font-size: 1.05rem; margin-top: 1.4rem; }
p.lead { color: #57606a; margin-top: 0; }
table { border-collapse: collapse; margin: .6rem 0 1rem; font-size: .92rem; }
th, td { border: 1px solid #d0d7de; padding: .3rem .6rem; text-align: left; vertical-align: top; }
th { background: #f6f8fa; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
tr.fails td.fail { color: #b42318; font-weight: 600; }
.unbounded { color: #57606a; }
.touches { color: #9a6700; font-weight: 600; }
figure { margin: 1.6rem 0; }
figure img { max-width: 100%; height: auto; border: 1px solid #d0d7de; }
figcaption { font-size: .92rem; color: #424a53; margin-top: .3rem; }
code, pre { font-family: ui-monospace, SFMono-Regular, Menlo, Consolas, monospace;
  font-size: .9rem; }
pre { background: #f6f8fa; border: 1px solid #d0d7de; padding: .6rem .8rem; overflow-x: auto; }
ul.shows li { margin-bottom: .4rem; }
td code { white-space: nowrap; }
footer { margin-top: 3rem; font-size: .85rem; color: #57606a; }
"""


# ---------------------------------------------------------------------------
# reading a study directory


def load_study(
    study_dir: str | os.PathLike[str],
) -> tuple[dict[str, Any], dict[str, dict[str, NDArray[np.float64]]]]:
    """``study.json`` of ``study_dir`` and the columns of every campaign's ``samples.csv``.

    A campaign whose ``samples.csv`` is missing has no columns (its figure
    series is left out; the numbers of ``study.json`` are still reported).
    """
    root = Path(study_dir)
    study: dict[str, Any] = json.loads((root / STUDY_JSON).read_text(encoding="utf-8"))
    columns: dict[str, dict[str, NDArray[np.float64]]] = {}
    for key in study["campaigns"]:
        path = root / key / _SAMPLES_CSV
        if path.exists():
            columns[key] = _read_samples(path)
    return study, columns


def _read_samples(path: Path) -> dict[str, NDArray[np.float64]]:
    with path.open(newline="", encoding="utf-8") as fh:
        reader = csv.reader(fh)
        header = next(reader)
        rows = [[float(v) if v.strip() else math.nan for v in row] for row in reader if row]
    data = np.asarray(rows, dtype=float).reshape(len(rows), len(header))
    return {name: data[:, i].copy() for i, name in enumerate(header)}


# ---------------------------------------------------------------------------
# reproduce


def _per_sample(mode: object) -> bool:
    """A mode flown sample by sample (re-optimisation), capped by ``reopt_samples``."""
    known = REGISTRY.get(str(mode))
    return known is not None and known.per_sample


def reproduce_command(study: Mapping[str, Any]) -> str:
    """``zpm study <scenario> --samples N ...``: every setting of this study's
    ``study.json`` written out (:func:`zpm.options.study_command`), so that the command,
    run as printed, re-creates the same settings.
    """
    settings = study.get("settings", {})
    source = str(settings.get("scenario_source") or "")
    scenario = source if source and not source.startswith("builtin:") else str(study["scenario"])
    return shlex.join(study_command(scenario, settings))


def _recommended_html(study: Mapping[str, Any]) -> str:
    """The mode study.json recommends, and why (its own numbers)."""
    rec = study.get("recommended_mode")
    parts = []
    if rec:
        worse = rec.get("worse_than_open_loop_in") or []
        parts.append(
            f'<p id="recommended">Recommended guidance mode: <strong>'
            f"{_e(_mode_label(str(rec['mode'])))}</strong> — {int(rec['failures'])} failed "
            f"samples over all campaigns against {int(rec['open_loop_failures'])} open loop; "
            + (
                "no more failures than open loop in any campaign."
                if not worse
                else f"more failures than open loop in: {_e(', '.join(worse))}."
            )
            + " Chosen among the modes flown with the full sample count: first those never "
            "worse than open loop, then the fewest failures outside the window campaign "
            "(whose draws go past every tolerance on purpose), then the largest window "
            "area.</p>"
        )
        declared = rec.get("declared")
        if declared:
            verdict = "agrees" if rec.get("agrees") else "does not agree"
            parts.append(
                f'<p id="declared">zpm recommends <strong>{_e(_mode_label(str(declared)))}'
                f"</strong> (<code>zpm.modes.RECOMMENDED</code>); this study {verdict}.</p>"
            )
    settings = study.get("settings", {})
    n_reopt = settings.get("reopt_samples")
    fewer = n_reopt is not None and int(n_reopt) < int(settings.get("samples", n_reopt + 1))
    if any(_per_sample(m) for m in settings.get("modes", [])) and fewer:
        parts.append(
            f"<p>Re-optimisation campaigns fly {int(n_reopt)} sample"
            f"{'' if int(n_reopt) == 1 else 's'} each "
            "(one full NLP solve per sample and update), not the full count: they are not "
            "comparable failure counts and are not candidates for the recommendation.</p>"
        )
    return "".join(parts)


# ---------------------------------------------------------------------------
# the page


def figure_captions(study: Mapping[str, Any]) -> dict[str, str]:
    """Figure key (:func:`zpm.report.study_figures.study_figures`) -> caption text."""
    caps: dict[str, str] = {}
    modes = ", ".join(_mode_label(m) for m in sf.study_modes(study))
    nominal = study.get("nominal", {})
    h_max_pct = (
        100.0 * float(nominal["h_max"]) / float(nominal["h_sat"])
        if nominal.get("h_max") and nominal.get("h_sat")
        else None
    )
    h_max_text = f" = {h_max_pct:.1f} % of h_sat" if h_max_pct else ""
    for group in sf.single_factor_groups(study):
        factor = _factor(study, group)
        spec = sf.axis_spec(study, factor)
        first = next(
            study["campaigns"][sf.campaign_key(group, m)]
            for m in sf.study_modes(study)
            if sf.campaign_key(group, m) in study["campaigns"]
        )
        caps[f"peak-{group}"] = (
            f"{sf.group_label(study, group)[0].upper()}{sf.group_label(study, group)[1:]} "
            f"({_range_text(study, factor, first.get('ranges') or {})}): peak CMG momentum "
            f"in % of h_sat against the {spec.label} ({spec.unit}), {modes} overlaid on the "
            f"same samples. Failures (saturation, 100 %) are crosses; the vertical lines are "
            f"each mode's tolerance limit (the smallest failing magnitude; thinner and labelled "
            f"'not bounded' when nothing failed); the dashed line is the design bound "
            f"h_max{h_max_text}."
        )
    if sf.WINDOW_GROUP in sf.study_groups(study):
        caps[sf.WINDOW_GROUP] = (
            "Coupled attitude and rate errors: success (dots) and failure (red crosses) over "
            "the attitude-error magnitude (principal angle, deg) and the rate-error magnitude "
            "(norm, mdeg/s), one panel per mode. The box from the origin is the uncertainty "
            "window — the largest-area box [0, a] × [0, r] with no failure inside; the dashed "
            "box is the sampled range. A window that touches the sampled range may be larger."
        )
    caps[sf.FAILURE_SUMMARY] = (
        "Failed samples (% of each campaign, count on the bar) by campaign and guidance mode."
    )
    return caps


def _summary_table(study: Mapping[str, Any]) -> str:
    modes = sf.study_modes(study)
    head = "".join(f"<th>{_e(_mode_label(m))}</th>" for m in modes)
    rows = []
    for group in sf.study_groups(study):
        factor = _factor(study, group)
        first = next(
            study["campaigns"][sf.campaign_key(group, m)]
            for m in modes
            if sf.campaign_key(group, m) in study["campaigns"]
        )
        if factor == sf.WINDOW_GROUP:
            measure = "uncertainty window a × r (deg × mdeg/s)"
        else:
            spec = sf.axis_spec(study, factor)
            measure = f"tolerance limit: {spec.label} ({spec.unit})"
        cells = []
        for mode in modes:
            summary = study["campaigns"].get(sf.campaign_key(group, mode))
            if summary is None:
                cells.append("<td>–</td>")
                continue
            if factor == sf.WINDOW_GROUP:
                value = _window_html(summary.get("window"))
            else:
                spec = sf.axis_spec(study, factor)
                value = _limit_html(spec, _limit_entry(summary, spec.column))
            cells.append(f"<td>{value}<br><small>{_e(_failures_text(summary))}</small></td>")
        rows.append(
            f'<tr data-group="{_e(group)}"><th>{_e(sf.group_label(study, group))}</th>'
            f"<td>{_e(_range_text(study, factor, first.get('ranges') or {}))}</td>"
            f"<td>{_e(measure)}</td>{''.join(cells)}</tr>"
        )
    return (
        '<table class="summary"><thead><tr><th>factor</th><th>sampled range</th>'
        f"<th>measure</th>{head}</tr></thead><tbody>{''.join(rows)}</tbody></table>"
    )


def _campaign_table(study: Mapping[str, Any]) -> str:
    rows = []
    for key, s in study["campaigns"].items():
        factor = str(s["factor"])
        if factor == sf.WINDOW_GROUP:
            result = _window_html(s.get("window"))
        else:
            spec = sf.axis_spec(study, factor)
            result = _limit_html(spec, _limit_entry(s, spec.column))
        fails = int(s["failures"])
        css = ' class="fails"' if fails else ""
        rows.append(
            f'<tr id="campaign-{_e(key)}" data-campaign="{_e(key)}"{css}>'
            f"<td><code>{_e(key)}</code></td><td>{_e(factor)}</td>"
            f"<td>{_e(_mode_label(str(s.get('guidance') or 'open')))}</td>"
            f'<td class="num">{_e(s["samples"])}</td>'
            f'<td class="num fail">{fails}</td>'
            f'<td class="num">{100.0 * float(s["failure_fraction"]):.1f} %</td>'
            f"<td>{result}</td>"
            f'<td class="num">{_num(s.get("peak_momentum_pct_max"))} %</td>'
            f'<td class="num">{_num(s.get("planned_peak_momentum_median"))}</td>'
            f'<td class="num">{_num(s.get("peak_momentum_median"))}</td>'
            f'<td class="num">{_e(s.get("updates_refused", "–"))}</td>'
            f'<td class="num">{_e(s.get("updates_fallback", "–"))}</td>'
            f'<td class="num">{_num(s.get("wall_time_s"))}</td></tr>'
        )
    return (
        '<table class="campaigns"><thead><tr><th>campaign</th><th>factor</th><th>guidance</th>'
        "<th>samples</th><th>failures</th><th>failed</th><th>tolerance limit / window</th>"
        "<th>max peak |h| (% of h_sat)</th><th>median planned peak |h|</th>"
        "<th>median flown peak |h|</th><th>plans refused or failed</th>"
        "<th>re-optimisations fallen back on the correction</th>"
        "<th>wall time (s)</th></tr></thead>"
        f"<tbody>{''.join(rows)}</tbody></table>"
    )


def _nominal_table(study: Mapping[str, Any]) -> str:
    n = study.get("nominal", {})
    momentum, _ = _units(study)
    h_sat = float(n.get("h_sat") or 0.0)

    def pct(v: Any) -> str:
        return f" ({100.0 * float(v) / h_sat:.1f} % of h_sat)" if v is not None and h_sat else ""

    formulation = str(n.get("formulation", "–"))
    if formulation == "slack":
        formulation = "slack (formulation S: the corrections need its costates)"
    rows = [
        ("scenario", study["scenario"]),
        ("scenario source", study.get("settings", {}).get("scenario_source", "–")),
        ("nominal formulation", formulation),
        ("LGL order N", n.get("order", "–")),
        ("cost", _num(n.get("cost"), 6)),
        (
            "peak |h| of the nominal",
            f"{_num(n.get('peak_momentum'), 5)} {momentum}{pct(n.get('peak_momentum'))}",
        ),
        ("h_max (design bound)", f"{_num(n.get('h_max'), 5)} {momentum}{pct(n.get('h_max'))}"),
        ("h_sat (capacity, 100 %)", f"{_num(n.get('h_sat'), 5)} {momentum}"),
        ("NLP iterations", n.get("iterations", "–")),
        ("nominal solve time", f"{_num(n.get('solve_time_s'))} s"),
    ]
    return _kv_table(rows)


def _kv_table(rows: Sequence[tuple[str, Any]]) -> str:
    body = "".join(f"<tr><th>{_e(k)}</th><td>{_e(v)}</td></tr>" for k, v in rows)
    return f'<table class="kv"><tbody>{body}</tbody></table>'


def _settings_table(study: Mapping[str, Any]) -> str:
    s = study.get("settings", {})
    momentum, torque = _units(study)
    ranges = s.get("campaign_ranges") or {}
    range_text = {
        "attitude_deg": "±{} deg on each YPR angle",
        "rate_mdeg_s": "±{} mdeg/s per axis",
        "momentum": f"±{{}} {momentum} per axis",
        "window_attitude_deg": "{} deg (window campaign: largest attitude-error magnitude)",
        "window_rate_mdeg_s": "{} mdeg/s (window campaign: largest rate-error magnitude)",
        "bias_torque": f"±{{}} {torque} per axis",
    }

    def describe(key: str, value: Any) -> str:
        if key == "inertia_frac":
            return f"{_num(value)} (±{_num(100.0 * float(value))} % on every inertia element)"
        return range_text.get(key, "{}").format(_num(value))

    update = s.get("update_interval_s")
    rows: list[tuple[str, Any]] = [
        ("samples per campaign", s.get("samples", "–")),
        ("window-campaign samples", s.get("window_samples", "–")),
        ("seed (every campaign and mode)", s.get("seed", "–")),
        ("guidance modes", ", ".join(_mode_label(str(m)) for m in s.get("modes", []))),
        (
            "correction update interval",
            f"{_num(update)} s" if update is not None else "initial time only",
        ),
        ("command interval", f"{_num(s.get('command_interval_s'))} s"),
        ("executor", f"{s.get('executor', '–')} (workers: {s.get('workers') or 'default'})"),
    ]
    rows += [(f"range {k}", describe(k, v)) for k, v in ranges.items() if v is not None]
    return _kv_table(rows)


def _software_table(study: Mapping[str, Any]) -> str:
    rows = [(k, v) for k, v in (study.get("software") or {}).items()]
    body = "".join(
        f'<tr data-package="{_e(k)}"><th>{_e(k)}</th><td><code>{_e(v)}</code></td></tr>'
        for k, v in rows
    )
    return f'<table class="software"><tbody>{body}</tbody></table>'


def _wall_time_text(study: Mapping[str, Any]) -> str:
    total = float(study.get("wall_time_s") or 0.0)
    campaigns = sum(float(s.get("wall_time_s") or 0.0) for s in study["campaigns"].values())
    solve = float(study.get("nominal", {}).get("solve_time_s") or 0.0)
    return (
        f"Wall time {total:.1f} s in all ({total / 60.0:.1f} min): nominal solve {solve:.1f} s, "
        f"{len(study['campaigns'])} campaigns {campaigns:.1f} s."
    )


def _png_uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def render_study_report(
    study: Mapping[str, Any], columns: Columns, *, pngs: Mapping[str, bytes] | None = None
) -> str:
    """The report page as a string (see the module docstring); ``pngs`` default
    :func:`zpm.report.study_figures.study_figure_pngs`.
    """
    figures = pngs if pngs is not None else sf.study_figure_pngs(study, columns)
    captions = figure_captions(study)
    scenario = str(study["scenario"])
    modes = ", ".join(_mode_label(m) for m in sf.study_modes(study))
    settings = study.get("settings", {})
    update = settings.get("update_interval_s")
    cadence = f"updates every {_num(update)} s" if update is not None else "initial-time updates"
    fig_html = []
    for k, (key, png) in enumerate(figures.items(), start=1):
        caption = captions.get(key, key)
        fig_html.append(
            f'<figure id="figure-{_e(key)}"><img src="{_png_uri(png)}" '
            f'alt="Figure {k}: {_e(key)}"><figcaption><strong>Figure {k}.</strong> '
            f"{_e(caption)}</figcaption></figure>"
        )
    shows = "".join(f"<li>{_e(s)}</li>" for s in what_this_shows(study, columns))
    command = reproduce_command(study)
    notes = []
    if update is not None and float(update) != 1000.0:
        notes.append(f"correction update interval {_num(update)} s")
    if list(settings.get("modes", [])) not in ([], list(StudySettings().modes)):
        notes.append(f"modes {', '.join(settings.get('modes', []))}")
    note = (
        f"<p>This study also used non-default settings ({_e('; '.join(notes))}): see the "
        "table below.</p>"
        if notes
        else ""
    )
    return f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>Robustness study — {_e(scenario)}</title>
<style>{_CSS}</style>
</head>
<body>
<h1>Robustness study — {_e(scenario)}</h1>
<p class="lead">Monte Carlo campaigns of the formulation-S nominal maneuver flown with
{_e(modes)} ({_e(cadence)}); a sample fails when the CMG momentum reaches h_sat (method.md §8).</p>

<h2 id="scenario">Scenario and nominal</h2>
{_nominal_table(study)}

<h2 id="summary">Tolerance limits and uncertainty windows</h2>
<p>Tolerance limit: the smallest perturbation magnitude that failed; when nothing failed it is
only known to exceed the largest magnitude sampled (“not bounded (≥ value)”).
Window: the largest-area box [0, a] × [0, r] of attitude-error magnitude × rate-error
magnitude with no failure inside.</p>
{_summary_table(study)}
{_recommended_html(study)}
{oracle_html(study, _mode_label)}

{noise_html(study)}

<h3>Every campaign</h3>
{_campaign_table(study)}

<h2 id="shows">What this shows</h2>
<ul class="shows">{shows}</ul>

<h2 id="figures">Figures</h2>
{"".join(fig_html)}

<h2 id="reproduce">Reproduce</h2>
<p>Every sample is drawn from its own generator seeded by (scenario, factor, seed, sample
index), so each sample is the same perturbation in every mode and on any executor:</p>
<pre id="command"><code>{_e(command)}</code></pre>
{note}
{_settings_table(study)}

<h2 id="software">Software</h2>
{_software_table(study)}
<p id="wall-time">{_e(_wall_time_text(study))}</p>

<footer>Generated by zpm {_e((study.get("software") or {}).get("zpm", ""))} from
<code>study.json</code>; self-contained: figures are embedded, no external resources.</footer>
</body>
</html>
"""


def write_study_report(
    study: Mapping[str, Any], columns: Columns, out_path: str | os.PathLike[str]
) -> Path:
    """Write the study's self-contained HTML report to ``out_path`` (atomically); its path."""
    return atomic_write_text(out_path, render_study_report(study, columns))


def write_study_dir_report(
    study_dir: str | os.PathLike[str], out_path: str | os.PathLike[str] | None = None
) -> Path:
    """:func:`load_study` then :func:`write_study_report`; default ``study_dir/report.html``."""
    study, columns = load_study(study_dir)
    return write_study_report(study, columns, out_path or Path(study_dir) / REPORT_NAME)


def write_combined_index(
    reports: Sequence[tuple[str, str]],
    out_path: str | os.PathLike[str],
    *,
    title: str = "zpm robustness studies",
    summaries: Mapping[str, str] | None = None,
) -> Path:
    """An index page linking several study reports; ``reports`` are ``(scenario name,
    path relative to the index)`` pairs, ``summaries`` optional one-line texts by name
    (e.g. :func:`headline`).  Written atomically; returns its path.
    """
    items = []
    for name, rel in reports:
        href = quote(Path(rel).as_posix(), safe="/#")
        extra = (summaries or {}).get(name)
        text = f"<br><small>{_e(extra)}</small>" if extra else ""
        items.append(f'<li><a href="{_e(href)}">{_e(name)}</a>{text}</li>')
    page = f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{_e(title)}</title>
<style>{_CSS}</style>
</head>
<body>
<h1>{_e(title)}</h1>
<p class="lead">One self-contained report per scenario: open loop, NOC and MPC flown on the
same perturbations (docs/method.md §8).</p>
<ul class="reports">{"".join(items)}</ul>
</body>
</html>
"""
    return atomic_write_text(out_path, page)
