"""The Markdown study report: summary tables of nominals, flights and campaigns, and figures.

The rows of :mod:`zpm.report.rows` (a solution's, a flight's, a campaign's)
become tables: :func:`render_report` turns them into Markdown with links relative to the
report's own directory, so the report directory can be moved or published as a whole.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

from zpm._version import __version__
from zpm.files import atomic_write_text
from zpm.report.rows import CampaignRow, FlightRow, GuidedRow, NominalRow, StudyLink

RowT = TypeVar("RowT")

__all__ = ["render_report", "timing_table", "write_report"]

_FIGURE_CAPTIONS = {
    "euler": "Euler angles (YPR)",
    "rates": "body rates",
    "momentum": "CMG momentum",
    "peak_momentum": "peak CMG momentum against the perturbation magnitude",
    "window": "success/failure map and uncertainty window",
    "variations": "variational states about the nominal (δθ, δω, δh)",
    "guided_momentum": "CMG momentum magnitude, guided vs open loop",
}


#: a table column: its header, and its cell of a row (``base``: the report's directory,
#: that links are relative to); header and cell declared together, so they cannot part
_Column = tuple[str, Callable[[RowT, Path], object]]


def _ms(value: float | None) -> str:
    return "—" if value is None else f"{1e3 * float(value):.3g}"


_TIMING_HEADER = (
    "method",
    "median (ms)",
    "mean (ms)",
    "std/mean",
    "p99 (ms)",
    "count",
    "median / reopt",
)
_TIMING_NAMES = {
    "noc": "NOC (full correction)",
    "mpc": "MPC (full correction)",
    "noc_gain": "NOC, precomputed gain",
    "mpc_gain": "MPC, precomputed gain",
    "bounded": "bound-aware (convex solve)",
    "reopt": "re-optimisation (warm start)",
}


def _reopt_name(timing: Mapping[str, Any]) -> str:
    """The re-optimisation row's label: its caps and how many updates fell back."""
    info = timing.get("reopt")
    if not isinstance(info, Mapping):
        return _TIMING_NAMES["reopt"]
    caps = []
    if info.get("max_iter") is not None:
        caps.append(f"<= {info['max_iter']} iterations")
    if info.get("time_budget_s") is not None:
        caps.append(f"<= {float(info['time_budget_s']):g} s")
    cap = ", ".join(caps) if caps else "uncapped"
    return f"re-optimisation ({cap}; {info.get('fallbacks', 0)} fell back to bound-aware)"


def timing_table(timing: Mapping[str, Any]) -> tuple[list[str], list[list[str]]]:
    """Header and rows of a :func:`zpm.correction.timing.timing_study` result."""
    rows = []
    ratios = timing.get("ratio_to_reopt_median") or {}
    for method, st in (timing.get("methods") or {}).items():
        mean, std = st.get("mean_s"), st.get("std_s")
        cv = "—" if not mean or std is None else f"{float(std) / float(mean):.2f}"
        ratio = ratios.get(method)
        rows.append(
            [
                _reopt_name(timing) if method == "reopt" else _TIMING_NAMES.get(method, method),
                _ms(st.get("median_s")),
                _ms(mean),
                cv,
                _ms(st.get("p99_s")),
                str(st.get("count", 0)),
                "1" if method == "reopt" else ("—" if ratio is None else f"{ratio:.2g}"),
            ]
        )
    return list(_TIMING_HEADER), rows


def _outcome_columns(
    yes: str, time_format: str, errors: str
) -> tuple[_Column[FlightRow | GuidedRow], ...]:
    """How a flight ended, the columns the flight and the guided tables share: peak ``|h|``,
    saturation (``yes`` and the time in ``time_format``), final errors (``errors`` heads
    their names).
    """
    return (
        ("peak |h|", lambda r, _: f"{r.peak_momentum:,.0f}"),
        ("% of h_sat", lambda r, _: f"{r.peak_momentum_pct:.1f}"),
        ("saturated", lambda r, _: _saturation_cell(r, yes, time_format)),
        (f"{errors}attitude error (deg)", lambda r, _: f"{r.attitude_error_deg:.3g}"),
        (f"{errors}rate error (mdeg/s)", lambda r, _: f"{r.rate_error_mdeg_s:.3g}"),
        (f"{errors}momentum error", lambda r, _: f"{r.momentum_error:,.0f}"),
    )


_GUIDED_COLUMNS: tuple[_Column[GuidedRow], ...] = (
    ("flight", lambda r, _: r.label),
    (
        "updates (failed)",
        lambda r, _: "—" if r.guidance == "open" else f"{r.updates} ({r.updates_failed})",
    ),
    *_outcome_columns("yes", "t = {:,.0f} s", ""),
    ("correction time median / p99 (ms)", lambda r, _: _compute_cell(r)),
    ("data", lambda r, base: "—" if r.json_path is None else _data_link(r.json_path, base)),
)


def _compute_cell(r: GuidedRow) -> str:
    if r.compute_median_s is None:
        return "—"
    return f"{_ms(r.compute_median_s)} / {_ms(r.compute_p99_s)}"


# ---------------------------------------------------------------------------
# rendering


def _link(path: Path, base: Path) -> str:
    """Relative POSIX link from ``base`` (a directory) to ``path``, safe in Markdown."""
    rel = Path(os.path.relpath(Path(path).resolve(), base.resolve())).as_posix()
    return f"<{rel}>" if any(c in rel for c in " ()<>") else rel


def _data_link(path: Path, base: Path) -> str:
    """The ``data`` cell of a table row: a link to the row's JSON file, named by its file name."""
    return f"[{path.name}]({_link(path, base)})"


def _saturation_cell(r: FlightRow | GuidedRow, yes: str, time_format: str) -> str:
    """``no``, or ``yes`` followed by the saturation time (``time_format``) when it is known."""
    if not r.saturated:
        return "no"
    if r.saturation_time_s is None:
        return yes
    return f"{yes}, {time_format.format(r.saturation_time_s)}"


def _cell(text: object) -> str:
    return str(text).replace("|", "\\|")


def _table(header: Sequence[str], rows: Sequence[Sequence[object]]) -> list[str]:
    """Lines of a Markdown table: ``header``, the separator, one line per row (``|`` escaped)."""
    lines = [
        "| " + " | ".join(_cell(h) for h in header) + " |",
        "|" + "|".join("---" for _ in header) + "|",
    ]
    lines += ["| " + " | ".join(_cell(c) for c in row) + " |" for row in rows]
    return lines


def _rows_table(columns: Sequence[_Column[RowT]], rows: Sequence[RowT], base: Path) -> list[str]:
    """Lines of the Markdown table of ``rows``, one column per entry of ``columns``."""
    return _table([h for h, _ in columns], [[cell(r, base) for _, cell in columns] for r in rows])


def _section(heading: str, paragraphs: Sequence[str], table: Sequence[str]) -> list[str]:
    """Lines of a report section: ``heading``, ``paragraphs`` and ``table``, each followed by
    an empty line.
    """
    lines = [heading, ""]
    for text in paragraphs:
        lines += [text, ""]
    return [*lines, *table, ""]


def _notes(rows: Sequence[FlightRow | CampaignRow]) -> list[str]:
    """A bullet per row with a note (``* label: note``) and an empty line; none without notes."""
    notes = [f"* {r.label}: {r.note}" for r in rows if r.note]
    return [*notes, ""] if notes else []


def _units_note(rows: Sequence[NominalRow | FlightRow]) -> str:
    units = sorted({r.momentum_unit for r in rows})
    return ", ".join(units) if units else "momentum unit"


_NOMINAL_COLUMNS: tuple[_Column[NominalRow], ...] = (
    ("scenario", lambda r, _: r.scenario),
    ("formulation", lambda r, _: r.formulation),
    ("order N (nodes)", lambda r, _: f"{r.order} ({r.order + 1})"),
    ("status", lambda r, _: r.status),
    ("cost", lambda r, _: f"{r.cost:.6g} ({r.torque_unit})²·{r.time_unit}"),
    ("effort ∫uᵀu dt", lambda r, _: f"{r.effort:.6g} ({r.torque_unit})²·{r.time_unit}"),
    ("peak |h| at nodes", lambda r, _: f"{r.peak_momentum_node:,.0f}"),
    ("peak |h| interpolated", lambda r, _: f"{r.peak_momentum_interpolated:,.0f}"),
    ("h_max", lambda r, _: f"{r.h_max:,.0f}"),
    ("iterations", lambda r, _: r.iterations),
    ("solve time (s)", lambda r, _: f"{r.solve_time_s:.2f}"),
    ("data", lambda r, base: _data_link(r.json_path, base)),
)
_FLIGHT_COLUMNS: tuple[_Column[FlightRow], ...] = (
    ("flight", lambda r, _: r.label),
    ("scenario", lambda r, _: r.scenario),
    ("nominal", lambda r, _: r.formulation),
    ("command interval (s)", lambda r, _: f"{r.command_interval_s:g}"),
    ("initial-state perturbation", lambda r, _: r.perturbation),
    *_outcome_columns("**yes**", "at t = {:.0f} s", "final "),
    ("data", lambda r, base: _data_link(r.json_path, base)),
)
_CAMPAIGN_COLUMNS: tuple[_Column[CampaignRow], ...] = (
    ("factor", lambda r, _: r.factor),
    ("scenario", lambda r, _: r.scenario),
    (
        "guidance (nominal)",
        lambda r, _: f"{r.guidance} ({r.formulation})" if r.formulation else r.guidance,
    ),
    ("ranges", lambda r, _: r.ranges),
    ("samples", lambda r, _: f"{r.samples:,}"),
    ("seed", lambda r, _: r.seed),
    ("failures", lambda r, _: f"{r.failures:,}"),
    ("failure fraction", lambda r, _: f"{r.failure_fraction:.3f}"),
    ("tolerance limit", lambda r, _: r.tolerance_limit),
    ("window", lambda r, _: r.window),
    ("wall time (s)", lambda r, _: f"{r.wall_time_s:.2f}"),
    ("data", lambda r, base: _data_link(r.json_path, base)),
)


_CAMPAIGN_TEXT = (
    "Monte Carlo campaigns (method.md §8): single factors draw independent uniform perturbations "
    "per axis within ±range; a window campaign draws attitude and rate errors of uniform "
    "magnitude in [0, range] in a random direction. Each sample is flown in the nonlinear "
    "plant with a fixed-step batched RK4 integration, open loop (the nominal commands, no "
    "corrections) unless the guidance column says otherwise. A sample fails when its CMG "
    "momentum reaches h_sat. The tolerance limit is the smallest perturbation magnitude "
    "(attitude: principal angle; rate, momentum: Euclidean norm) among the failures — no "
    "sample below it failed; '> x (no failure)' means none failed up to the largest magnitude "
    "sampled. The uncertainty window is the largest-area box [0, a] × [0, r] over "
    "(attitude-error magnitude, rate-error magnitude) with no failure inside; when it touches "
    "the sampled range it may be larger."
)


def _figures(title: str, figs: Mapping[str, Path], base: Path) -> list[str]:
    lines = [title, ""]
    for key, path in figs.items():
        caption = _FIGURE_CAPTIONS.get(key, key)
        lines += [f"![{caption}]({_link(path, base)})", ""]
    return lines


# 12 parameters: one optional keyword per report section; zpm.report.write_report forwards them.
def render_report(
    report_path: str | os.PathLike[str],
    nominals: Sequence[NominalRow],
    flights: Sequence[FlightRow],
    *,
    title: str = "zpm report",
    intro: str = "",
    campaigns: Sequence[CampaignRow] = (),
    guided: Sequence[GuidedRow] = (),
    guided_text: str = "",
    guided_figures: Mapping[str, Path] | None = None,
    timing: Mapping[str, Any] | None = None,
    studies: Sequence[StudyLink] = (),
    studies_index: Path | None = None,
) -> str:
    """Markdown text of the report that will live at ``report_path`` (links relative to it).

    Optional sections: ``guided`` (the real-time case, docs/method.md §7.4: one row per
    guidance mode, ``guided_text`` above it, ``guided_figures`` below), ``timing`` (a
    :func:`zpm.correction.timing.timing_study` result) and ``studies`` (links to the
    HTML study reports and their ``studies_index``).
    """
    base = Path(report_path).parent
    out: list[str] = [f"# {title}", ""]
    if intro:
        out += [intro.strip(), ""]
    out += [f"Generated by zpm {__version__}.", ""]
    if nominals:
        out += _section(
            "## Nominal maneuvers",
            [
                "Cost: formulation Z (`zpm`) minimises ∫uᵀu dt; formulation S (`slack`) "
                "minimises ½∫(uᵀu + u_a²) dt, so the two costs are not directly comparable; "
                "the effort ∫uᵀu dt of the CMG torque (LGL quadrature) is, for both. "
                "Peak |h| at nodes is what the NLP constrains; the interpolated peak is the "
                "maximum of the barycentric interpolant between nodes, which is what the "
                f"command generator samples. Momentum in {_units_note(nominals)}."
            ],
            _rows_table(_NOMINAL_COLUMNS, nominals, base),
        )
    if flights:
        out += _section(
            "## Flights",
            [
                "Open-loop flights of the nominal commands (PD law, zero-order hold) in the "
                "nonlinear plant with CMG saturation. A flight that reaches h_sat has lost "
                "control authority and counts as failed; its peak is reported as 100 % of "
                "capacity. Final errors are against the scenario's target state at t_f. "
                f"Momentum in {_units_note(flights)}."
            ],
            _rows_table(_FLIGHT_COLUMNS, flights, base),
        )
        out += _notes(flights)
    if campaigns:
        out += _section(
            "## Robustness campaigns",
            [_CAMPAIGN_TEXT],
            _rows_table(_CAMPAIGN_COLUMNS, campaigns, base),
        )
        out += _notes(campaigns)
    if guided:
        out += _section(
            "## Real-time corrections (docs/method.md §7.4)",
            [
                *([guided_text.strip()] if guided_text else []),
                f"Momentum in {guided[0].momentum_unit}.",
            ],
            _rows_table(_GUIDED_COLUMNS, guided, base),
        )
        if guided_figures:
            out += _figures("Guided flights, overlaid:", guided_figures, base)
    if timing:
        out += _section(
            "## Correction compute time",
            [
                f"Wall-clock time per update on this machine (single-threaded Python), "
                f"{timing.get('cases')} perturbed cases × "
                f"{len(timing.get('update_times_s') or [])} update times, "
                f"{timing.get('repeats')} repeats for the fast methods; compare "
                "ratios measured in the same run. Each method's first repeat follows "
                "the other methods' calls and runs with cold caches, so with few "
                "repeats the medians include it (`make bench` times 5 repeats of 8 "
                "cases and, separately, updates after idling)."
            ],
            _table(*timing_table(timing)),
        )
    if studies:
        out += [
            "## Robustness studies (open loop, NOC, MPC)",
            "",
            "Self-contained HTML reports of the corrected robustness study (docs/method.md §8), "
            "reduced sample counts for the demo:",
            "",
        ]
        if studies_index is not None:
            out += [f"* [index of the study reports]({_link(studies_index, base)})"]
        for st in studies:
            extra = f" — {st.headline}" if st.headline else ""
            out += [f"* [{st.scenario}]({_link(st.path, base)}){extra}"]
        out += [""]
    if nominals or flights or campaigns:
        out += ["## Figures", ""]
    names = [r.scenario for r in nominals] + [r.scenario for r in flights]
    for scenario in dict.fromkeys(names + [r.scenario for r in campaigns]):
        desc = next((r.description for r in nominals if r.scenario == scenario), "")
        out += [f"### {scenario}" + (f" — {desc}" if desc else ""), ""]
        for n in (r for r in nominals if r.scenario == scenario):
            out += _figures(
                f"#### Nominal, formulation {n.formulation} (N = {n.order})", n.figures, base
            )
        for f in (r for r in flights if r.scenario == scenario):
            out += _figures(f"#### Flight: {f.label}", f.figures, base)
        for c in (r for r in campaigns if r.scenario == scenario):
            out += _figures(
                f"#### Campaign: {c.factor}, {c.guidance}, {c.samples:,} samples (seed {c.seed})",
                c.figures,
                base,
            )
    return "\n".join(out).rstrip() + "\n"


def write_report(
    report_path: str | os.PathLike[str],
    nominals: Sequence[NominalRow],
    flights: Sequence[FlightRow],
    **sections: Any,
) -> Path:
    """Render the report and write it to ``report_path`` atomically (``sections``: the
    keywords of :func:`render_report`: title, intro and the optional sections).
    """
    return atomic_write_text(report_path, render_report(report_path, nominals, flights, **sections))
