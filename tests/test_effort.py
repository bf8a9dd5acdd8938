"""Comparable costs (issue 11 item 5): ``effort`` = ∫uᵀu dt of the CMG torque for every formulation.

Formulation Z's own objective is that integral; S's is ½∫(uᵀu + u_a²) dt, so
their ``cost`` values cannot be compared.  ``effort`` is one definition for
both, by the LGL quadrature of the node data, in ``nominal.json`` and in the
Markdown report.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from zpm import report
from zpm.lgl import lgl
from zpm.nominal import Solution
from zpm.scenario import Scenario


def _quadrature_of_node_data(data: dict[str, object]) -> float:
    """∫uᵀu dt from nominal.json alone: per segment (T_s/2) Σ_j w_j |u_j|² (method.md §4, (P2))."""
    times = np.asarray(data["times"], dtype=float)
    u = np.asarray(data["controls"], dtype=float)[:, 0:3]
    total, start = 0.0, 0
    for order in data["segments"]:  # type: ignore[attr-defined]
        idx = np.arange(start, start + int(order) + 1)
        half = (times[idx[-1]] - times[idx[0]]) / 2.0
        total += half * float(np.asarray(lgl(int(order)).weights) @ np.sum(u[idx] ** 2, axis=1))
        start += int(order)
    assert start == times.size - 1
    return total


@pytest.mark.parametrize("name", ["nominal12_z", "nominal12_s"])
def test_effort_in_nominal_json_is_the_quadrature_of_its_node_data(
    name: str, iss12: Scenario, tmp_path: Path, request: pytest.FixtureRequest
) -> None:
    sol: Solution = request.getfixturevalue(name)
    files = report.write_nominal(tmp_path / name, iss12, sol)
    data = json.loads(files.json.read_text())
    assert data["effort"] == pytest.approx(_quadrature_of_node_data(data), rel=1e-12)
    assert Solution.load(files.json).effort == pytest.approx(data["effort"], rel=1e-14)
    if sol.formulation == "inequality":
        assert data["effort"] == pytest.approx(data["cost"], rel=1e-12)  # Z's objective is it
    else:
        # S's own cost halves the integral and adds u_a²: the effort is not the cost
        assert abs(data["effort"] / data["cost"] - 1.0) > 0.1


def test_effort_orders_the_formulations_as_the_control_effort_does(
    nominal12_z: Solution, nominal12_s: Solution
) -> None:
    # Z minimises ∫uᵀu dt under the same bound, so no feasible S design spends less
    assert nominal12_z.effort < nominal12_s.effort
    assert nominal12_s.cost < nominal12_z.cost  # what the raw costs would wrongly suggest


def test_report_shows_the_effort_of_nominal_json(
    iss12: Scenario, nominal12_s: Solution, tmp_path: Path
) -> None:
    files = report.write_nominal(tmp_path / "nom", iss12, nominal12_s)
    row = report.nominal_row(nominal12_s, iss12, json_path=files.json, figures=files.figures)
    text = report.render_report(tmp_path / "r.md", [row], [])
    header = next(line for line in text.splitlines() if line.startswith("| scenario"))
    cells = [c.strip() for c in header.strip("|").split("|")]
    col = cells.index("effort ∫uᵀu dt")
    line = next(line for line in text.splitlines() if line.startswith(f"| {iss12.name}"))
    shown = float(re.split(r"\s", [c.strip() for c in line.strip("|").split("|")][col])[0])
    effort = json.loads(files.json.read_text())["effort"]
    assert shown == pytest.approx(effort, rel=1e-5)  # printed to 6 significant digits
