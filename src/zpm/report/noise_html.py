"""The study report's sensor section: failures with and without sensor noise.

A study flown with ``zpm study --noise`` (docs/method.md §12) flies every guided
campaign on the sensors and, beside it, on perfect sensors (its noise-free twin in
``noise-free/``); this section sets the two side by side per campaign group and
guided mode, with the model-error estimate's accuracy and σ at the last update.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from zpm.report import study_figures as sf
from zpm.report.study_text import _e, _mode_label, _num, _ratio, _units


def _pct(value: Any, scale: float = 100.0) -> str:
    return "–" if value is None else f"{_num(scale * float(value))} %"


def noise_html(study: Mapping[str, Any]) -> str:
    """Failures with and without sensor noise, per campaign group and guided mode (a study
    flown with ``--noise``; docs/method.md §12), with the estimate's accuracy and σ.
    """
    rows = []
    modes = sf.study_modes(study)
    h_sat = float((study.get("nominal") or {}).get("h_sat") or math.nan)
    for group in sf.study_groups(study):
        for mode in modes:
            s = study["campaigns"].get(sf.campaign_key(group, mode))
            if s is None or s.get("noise_free") is None:
                continue
            free = s["noise_free"]
            n = int(s["samples"])
            diff = int(s["failures"]) - int(free["failures"])
            ratio = _ratio(float(s.get("wall_time_s") or 0.0), float(free["wall_time_s"] or 0.0))
            peak = s.get("planned_peak_momentum_max")
            rows.append(
                f'<tr data-campaign="{_e(s.get("label") or group)}-{_e(mode)}">'
                f"<th>{_e(sf.group_label(study, group))}</th><td>{_e(_mode_label(mode))}</td>"
                f'<td class="num fail">{_e(s["failures"])}/{n}</td>'
                f'<td class="num">{_e(free["failures"])}/{_e(free["samples"])}</td>'
                f'<td class="num">{diff:+d} ({100.0 * diff / max(n, 1):+.1f} %)</td>'
                f'<td class="num">{_pct(None if peak is None else float(peak) / h_sat)}</td>'
                f'<td class="num">{_pct(s.get("posterior_inertia_error_median"))}</td>'
                f'<td class="num">{_num(s.get("posterior_bias_error_median"))}</td>'
                f'<td class="num">{_num(s.get("estimate_bias_std_median"))}</td>'
                f'<td class="num">{_pct(s.get("estimate_within_2sigma_mean"))}</td>'
                f'<td class="num">{_e(ratio or "–")}</td></tr>'
            )
    if not rows:
        return ""
    noise = (study.get("settings") or {}).get("noise") or {}
    keys = ", ".join(f"{k}={v:g}" for k, v in sorted(noise.items()))
    _, torque = _units(study)
    return (
        '<h3 id="noise">With and without sensor noise</h3>'
        f"<p>Every guided campaign was flown on the sensors ({_e(keys)}) and, beside it, on "
        "perfect sensors (the same samples; the campaign directory <code>noise-free/</code>). "
        "The estimate columns are the last update's Bayesian posterior against each sample's "
        "truth (medians; the 2σ share pooled over the 9 parameters and the samples).</p>"
        '<table class="noise"><thead><tr><th>factor</th><th>guidance</th>'
        "<th>failures, noise</th><th>failures, no noise</th><th>difference (% of samples)</th>"
        "<th>max planned peak |h| (% of h_sat)</th><th>ΔJ error (% of J_ref)</th>"
        f"<th>bias error ({_e(torque)})</th><th>bias σ ({_e(torque)})</th>"
        "<th>truth within 2σ</th><th>wall time, noise / no noise</th></tr></thead>"
        f"<tbody>{''.join(rows)}</tbody></table>"
    )
