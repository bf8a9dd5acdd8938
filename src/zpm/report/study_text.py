"""The study report's words: numbers as text and what the numbers show (docs/campaigns.md).

Formatting of limits, windows and failure counts, and the sentences of the report's
"What this shows" and headline, from ``study.json`` and the campaigns' columns alone.
:mod:`zpm.report.study_html` lays them out on the page.
"""

from __future__ import annotations

import html
import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from zpm.modes import OPEN
from zpm.report import study_figures as sf

Columns = Mapping[str, Mapping[str, ArrayLike]]
_REFERENCE_SAMPLES = 250  # docs/method.md §8 reference campaigns
_INITIAL_STATE_FACTORS = ("attitude", "rate", "momentum")
_MODEL_ERROR_FACTORS = ("inertia", "bias")


# ---------------------------------------------------------------------------
# numbers as text


def _num(value: float | None, digits: int = 3) -> str:
    if value is None or not math.isfinite(float(value)):
        return "–"
    v = float(value)
    if abs(v) >= 10**digits:
        return f"{v:,.0f}"
    return f"{v:.{digits}g}"


def _e(value: Any) -> str:
    return html.escape(str(value), quote=True)


def _mode_label(mode: str) -> str:
    return sf.MODE_LABELS.get(mode, mode)


def _units(study: Mapping[str, Any]) -> tuple[str, str]:
    units = study.get("settings", {}).get("units", {})
    return (
        sf.pretty_unit(str(units.get("momentum", "momentum unit"))),
        sf.pretty_unit(str(units.get("torque", "torque unit"))),
    )


def _range_text(study: Mapping[str, Any], factor: str, ranges: Mapping[str, Any]) -> str:
    """The sampled range of a campaign in words, with units."""
    momentum, torque = _units(study)
    r = {k: float(v) for k, v in ranges.items() if v is not None}
    if factor == "attitude" and "attitude_deg" in r:
        return f"±{_num(r['attitude_deg'])} deg on each YPR angle"
    if factor == "rate" and "rate_mdeg_s" in r:
        return f"±{_num(r['rate_mdeg_s'])} mdeg/s per axis"
    if factor == "momentum" and "momentum" in r:
        return f"±{_num(r['momentum'])} {momentum} per axis"
    if factor == "window" and "attitude_deg" in r and "rate_mdeg_s" in r:
        return (
            f"magnitudes uniform in [0, {_num(r['attitude_deg'])}] deg and "
            f"[0, {_num(r['rate_mdeg_s'])}] mdeg/s, random directions"
        )
    if factor == "inertia" and "inertia_frac" in r:
        return f"±{_num(100.0 * r['inertia_frac'])} % on every inertia element"
    if factor == "bias" and "bias_torque" in r:
        return f"±{_num(r['bias_torque'])} {torque} per axis"
    return ", ".join(f"{k} = {_num(v)}" for k, v in r.items())


def _limit_entry(summary: Mapping[str, Any], column: str) -> Mapping[str, Any] | None:
    entry = (summary.get("tolerance_limit") or {}).get(column)
    return entry if isinstance(entry, Mapping) else None


def _limit_html(spec: sf.AxisSpec, entry: Mapping[str, Any] | None) -> str:
    if entry is None or entry.get("value") is None:
        return "–"
    value = float(entry["value"])
    if entry.get("bounded"):
        return _e(spec.text(value))
    return f'<span class="unbounded">not bounded (≥ {_e(spec.text(value))})</span>'


def _limit_words(spec: sf.AxisSpec, entry: Mapping[str, Any] | None) -> str:
    if entry is None or entry.get("value") is None:
        return "no tolerance limit"
    value = float(entry["value"])
    if entry.get("bounded"):
        return f"tolerance limit {spec.text(value)}"
    return f"no failure up to {spec.text(value)} sampled (not bounded)"


def _window_html(window: Mapping[str, Any] | None) -> str:
    if not window:
        return "–"
    text = (
        f"{_num(window['attitude_deg'])} deg × {_num(window['rate_mdeg_s'])} mdeg/s "
        f"(area {_num(window.get('area'))} deg·mdeg/s)"
    )
    out = _e(text)
    if window.get("touches_range"):
        out += ' <span class="touches">touches sampled range (may be larger)</span>'
    return out


def _failures_text(summary: Mapping[str, Any]) -> str:
    return f"{summary['failures']}/{summary['samples']} failed"


# ---------------------------------------------------------------------------
# "what this shows"


def _ratio(new: float, old: float) -> str | None:
    if old <= 0.0:
        return None
    return f"{new / old:.2f}×"


def _window_sentences(study: Mapping[str, Any]) -> list[str]:
    group = sf.WINDOW_GROUP
    windows = {
        mode: study["campaigns"][sf.campaign_key(group, mode)].get("window")
        for mode in sf.study_modes(study)
        if sf.campaign_key(group, mode) in study["campaigns"]
    }
    windows = {m: w for m, w in windows.items() if w}
    if not windows:
        return []
    parts = []
    for mode, w in windows.items():
        touch = " (touches the sampled range: a lower bound)" if w.get("touches_range") else ""
        parts.append(
            f"{_mode_label(mode)} {_num(w['attitude_deg'])} deg × {_num(w['rate_mdeg_s'])} mdeg/s"
            f"{touch}"
        )
    out = [
        "Uncertainty window (largest-area failure-free box [0, a] × [0, r] of attitude-error "
        "and rate-error magnitudes): " + "; ".join(parts) + "."
    ]
    base = windows.get(OPEN)
    if base is None:
        return out
    for mode, w in windows.items():
        if mode == OPEN:
            continue
        wide_a = _ratio(float(w["attitude_deg"]), float(base["attitude_deg"]))
        wide_r = _ratio(float(w["rate_mdeg_s"]), float(base["rate_mdeg_s"]))
        area = _ratio(float(w.get("area") or 0.0), float(base.get("area") or 0.0))
        if wide_a is None or wide_r is None or area is None:
            out.append(
                f"Open loop has no failure-free window (a side is 0); {_mode_label(mode)} "
                f"keeps {_num(w['attitude_deg'])} deg × {_num(w['rate_mdeg_s'])} mdeg/s."
            )
            continue
        out.append(
            f"{_mode_label(mode)}'s window is {wide_a} open loop's in attitude and {wide_r} "
            f"in rate (area {area})."
        )
    return out


def _median_final_error(columns: Columns, key: str, column: str) -> float | None:
    cols = columns.get(key)
    if cols is None or column not in cols or "saturated" not in cols:
        return None
    err = np.asarray(cols[column], dtype=float)
    ok = np.asarray(cols["saturated"], dtype=float) < 0.5
    err = err[ok & np.isfinite(err)]
    return float(np.median(err)) if err.size else None


def _factor_sentence(
    study: Mapping[str, Any], columns: Columns, group: str, prefix: str = ""
) -> str:
    campaigns = {
        mode: study["campaigns"][sf.campaign_key(group, mode)]
        for mode in sf.study_modes(study)
        if sf.campaign_key(group, mode) in study["campaigns"]
    }
    first = next(iter(campaigns.values()))
    factor = str(first["factor"])
    spec = sf.axis_spec(study, factor)
    label = sf.group_label(study, group)
    detail = "; ".join(
        f"{_mode_label(m)} {_failures_text(s)}, {_limit_words(spec, _limit_entry(s, spec.column))}"
        for m, s in campaigns.items()
    )
    sampled = _range_text(study, factor, first.get("ranges") or {})
    head = f"{prefix}{label}" if prefix else f"{label[0].upper()}{label[1:]}"
    sentence = f"{head} ({sampled}): {detail}."
    open_summary = campaigns.get(OPEN)
    corrected = {m: s for m, s in campaigns.items() if m != OPEN}
    if open_summary is None or not corrected:
        return sentence
    base = int(open_summary["failures"])
    counts = {m: int(s["failures"]) for m, s in corrected.items()}
    names = " and ".join(_mode_label(m) for m in corrected)
    if all(c < base for c in counts.values()):
        verdict = f"the corrections help: {names} fail less often than open loop"
        verdict += f" ({', '.join(str(c) for c in counts.values())} vs {base})."
    elif all(c > base for c in counts.values()):
        verdict = f"the corrections hurt: {names} fail more often than open loop"
        verdict += f" ({', '.join(str(c) for c in counts.values())} vs {base})."
    elif all(c == base for c in counts.values()):
        verdict = f"the corrections make no difference to the failures ({base} in every mode)."
    else:
        verdict = (
            "mixed: "
            + ", ".join(f"{_mode_label(m)} {c} vs {base} open loop" for m, c in counts.items())
            + "."
        )
    sentence += f" Here {verdict}"
    if factor in _MODEL_ERROR_FACTORS:
        errors = {
            m: _median_final_error(columns, sf.campaign_key(group, m), "attitude_error_deg")
            for m in campaigns
        }
        if all(v is not None for v in errors.values()):
            sentence += (
                " Median final attitude error of the samples that did not saturate: "
                + ", ".join(f"{_mode_label(m)} {_num(v)} deg" for m, v in errors.items())
                + "."
            )
        if any(c > base for c in counts.values()):
            sentence += (
                " With a model error the corrections re-target the exact final state from "
                "wherever the vehicle has drifted to, and the last update plans a fast, "
                "momentum-hungry return; the open loop tolerates the drift by missing the "
                "target (docs/corrections.md)."
            )
    return sentence


def what_this_shows(study: Mapping[str, Any], columns: Columns) -> list[str]:
    """Plain-text findings generated from the study's numbers (one string per finding)."""
    out = _window_sentences(study)
    groups = sf.single_factor_groups(study)
    initial = [g for g in groups if _factor(study, g) in _INITIAL_STATE_FACTORS]
    model = [g for g in groups if _factor(study, g) in _MODEL_ERROR_FACTORS]
    other = [g for g in groups if g not in initial and g not in model]
    for group in initial + other:
        out.append(_factor_sentence(study, columns, group))
    for group in model:
        out.append(
            _factor_sentence(study, columns, group, "Model error the optimiser did not see — ")
        )
    out.extend(_noise_sentences(study))
    samples = study.get("settings", {}).get("samples")
    if isinstance(samples, int) and samples < _REFERENCE_SAMPLES:
        out.append(
            f"This study flies {samples} samples per campaign (the docs/method.md §8 reference is "
            f"{_REFERENCE_SAMPLES}): differences of a few failures are within sampling noise."
        )
    return out


def _noise_sentences(study: Mapping[str, Any]) -> list[str]:
    """Per guided mode of a study with sensor noise: its failures with and without noise."""
    out = []
    for mode in sf.study_modes(study):
        pairs = [
            (group, s, s["noise_free"])
            for group in sf.study_groups(study)
            if (s := study["campaigns"].get(sf.campaign_key(group, mode))) is not None
            and s.get("noise_free") is not None
        ]
        if not pairs:
            continue
        noisy = sum(int(s["failures"]) for _, s, _ in pairs)
        clean = sum(int(f["failures"]) for _, _, f in pairs)
        group, s, f = max(pairs, key=lambda p: abs(int(p[1]["failures"]) - int(p[2]["failures"])))
        diff = int(s["failures"]) - int(f["failures"])
        worst = (
            "every campaign failed as many samples as on perfect sensors"
            if diff == 0
            else f"the largest difference was {diff:+d} samples "
            f"({100.0 * diff / max(int(s['samples']), 1):+.1f} % of them) in "
            f"{sf.group_label(study, group)}"
        )
        out.append(
            f"With sensor noise {_mode_label(mode)} failed {noisy} samples over its "
            f"{len(pairs)} campaigns, against {clean} on perfect sensors; {worst}."
        )
    return out


def _factor(study: Mapping[str, Any], group: str) -> str:
    for mode in sf.study_modes(study):
        summary = study["campaigns"].get(sf.campaign_key(group, mode))
        if summary is not None:
            return str(summary["factor"])
    raise KeyError(group)


def headline(study: Mapping[str, Any]) -> str:
    """One line for an index page: the window of every mode, or the failures."""
    sentences = _window_sentences(study)
    if sentences:
        return " ".join(sentences)
    total = sum(int(s["failures"]) for s in study["campaigns"].values())
    return f"{len(study['campaigns'])} campaigns, {total} failed samples in all."
