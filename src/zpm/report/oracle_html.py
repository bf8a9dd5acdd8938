"""The study report's oracle section: failures per mode against what could not be saved.

``study.json`` ``oracle`` (``zpm study --oracle``, docs/method.md §11) holds, per
campaign group, the samples every mode fails and the oracle found no plan for
(``unrecoverable``), how they split (proved, undecided), and the oracle's misses.
"""

from __future__ import annotations

import html
from collections.abc import Callable, Mapping
from typing import Any


def oracle_html(study: Mapping[str, Any], label: Callable[[str], str]) -> str:
    """The section's HTML (empty when the study did not ask the oracle)."""
    oracle = study.get("oracle")
    if not oracle:
        return ""
    campaigns = study.get("campaigns", {})
    modes: list[str] = []
    for s in campaigns.values():
        mode = str(s.get("guidance", "open"))
        if mode not in modes:
            modes.append(mode)
    head = "".join(f"<th>{html.escape(label(m))}</th>" for m in modes)
    rows = []
    for group, entry in oracle.items():
        cells = []
        for m in modes:
            s = campaigns.get(f"{group}-{m}")
            if s is None:
                cells.append("<td>–</td>")
                continue
            fewer = int(s["samples"]) != int(entry["samples"])
            text = f"{int(s['failures'])}" + (f" of {int(s['samples'])}" if fewer else "")
            cells.append(f"<td>{text}</td>")
        split = f"{int(entry['proved'])} proved, {int(entry['undecided'])} undecided"
        rows.append(
            f"<tr><td>{html.escape(group)}</td><td>{int(entry['samples'])}</td>"
            f"<td><strong>{int(entry['unrecoverable'])}</strong> ({split})</td>"
            f"<td>{int(entry['misses'])}</td>{''.join(cells)}</tr>"
        )
    seconds = study.get("settings", {}).get("oracle_wall_time_s")
    cost = "" if seconds is None else f" The oracle took {float(seconds):.0f} s."
    return f"""
<h3 id="oracle">Can the failed flights be saved? (the oracle)</h3>
<p>For every sample the recommended mode fails, the oracle searched offline for a plan
from that start, with the true plant, and flew it (docs/method.md §11). Unrecoverable:
every mode fails the sample and no plan was found (a proof, or undecided). A miss: the
oracle found no plan, yet some mode flies the sample. Failures per mode are out of the
group's samples.{cost}</p>
<table><thead><tr><th>campaign</th><th>samples</th><th>unrecoverable</th><th>oracle misses</th>
{head}</tr></thead><tbody>{"".join(rows)}</tbody></table>
"""
