"""No plan that breaks its own problem is reported as solved; equivalent inputs give one design.

Issue 10 items 1 and 4: 12A.1 squeezed into 1500 s or 3000 s cannot be flown
within h_max, yet IPOPT reports ``Solve_Succeeded`` on formulation S (peak
|h| 65,630 at the nodes, slack invariant 4.5e9).  And a boundary quaternion
written as −q (the same attitude) sent the initial guess the long way round.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from helpers import zpm_here

from zpm import scenario
from zpm.nominal import ConvergenceError, Solution, solve, verify
from zpm.nominal.problem import shortest_arc_slerp

ISS12 = "iss-12a1-yaw90"


def _squeezed(tf: float) -> scenario.Scenario:
    return dataclasses.replace(scenario.load(ISS12), name=f"squeezed-{tf:g}", tf=tf)


@pytest.mark.parametrize("tf", [1500.0, 3000.0])
@pytest.mark.parametrize("formulation", ["inequality", "slack"])
def test_infeasible_horizon_is_never_reported_as_solved(tf: float, formulation: str) -> None:
    with pytest.raises(ConvergenceError) as err:
        solve(_squeezed(tf), formulation)
    if formulation == "slack":
        # IPOPT says it succeeded; the check against the problem says otherwise
        assert err.value.status == "Solve_Succeeded"
        assert err.value.condition is not None
        assert "momentum bound" in err.value.condition and "slack invariant" in err.value.condition
        assert "violates" in str(err.value)


def test_check_names_each_violated_condition(nominal12_s: Solution) -> None:
    sc = scenario.load(ISS12)
    assert verify.violations(sc, nominal12_s) == []
    bad_states = nominal12_s.states.copy()
    bad_states[-1, 0] += 1e-4  # final rate off by 1e-4 rad/s
    bad_states[5, 10] *= 1.5  # slack no longer matches |h|
    bad = dataclasses.replace(nominal12_s, states=bad_states)
    found = verify.violations(sc, bad)
    assert any("final rate" in v for v in found)
    assert any("slack invariant" in v for v in found)
    with pytest.raises(ConvergenceError, match="final rate"):
        verify.check(sc, bad)
    tight = dataclasses.replace(sc, h_max=0.99 * nominal12_s.peak_momentum)
    assert any("momentum bound" in v for v in verify.violations(tight, nominal12_s))


def test_simulate_with_noc_guidance_exits_1_on_the_infeasible_file(tmp_path: Path) -> None:
    path = tmp_path / "squeezed.toml"
    path.write_text(scenario.to_toml(_squeezed(1500.0)))
    # the check and its exit status are the library's and the CLI's: in this process
    proc = zpm_here(
        "simulate", path, "--guidance", "noc", "--out", tmp_path / "out", cwd=tmp_path,
        timeout=300,
    )  # fmt: skip
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("zpm: error: ") and "violates" in last and "momentum bound" in last
    assert not (tmp_path / "out" / "simulation.json").exists()


def test_shortest_arc_guess_starts_on_q0_as_given() -> None:
    sc = scenario.load(ISS12)
    q0, qf = np.asarray(sc.initial.quaternion), np.asarray(sc.final.quaternion)
    s = np.linspace(0.0, 1.0, 11)
    for a, b in ((q0, qf), (-q0, qf), (q0, -qf), (-q0, -qf)):
        q = shortest_arc_slerp(a, b, s)
        np.testing.assert_allclose(q[0], a, atol=1e-12)
        assert abs(abs(np.dot(q[-1], b)) - 1.0) < 1e-12
        assert np.all(np.einsum("ij,ij->i", q[1:], q[:-1]) > 0.0)  # one continuous sign
        # the short arc: the principal angle of q0 to qf (about 107°), never 360° minus it
        total = 2.0 * np.arccos(np.clip(np.einsum("ij,ij->i", q[1:], q[:-1]), -1, 1)).sum()
        assert total == pytest.approx(2.0 * np.arccos(abs(np.dot(q0, qf))), rel=1e-9)


@pytest.mark.parametrize("formulation", ["inequality", "slack"])
@pytest.mark.parametrize("end", ["initial", "final"])
def test_negated_boundary_quaternion_gives_the_same_design(
    iss12: scenario.Scenario, end: str, formulation: str, request: pytest.FixtureRequest
) -> None:
    base: Solution = request.getfixturevalue(f"nominal12_{'s' if formulation == 'slack' else 'z'}")
    b = getattr(iss12, end)
    flipped = dataclasses.replace(
        iss12, **{end: dataclasses.replace(b, quaternion=-np.asarray(b.quaternion))}
    )
    sol = solve(flipped, formulation)
    assert sol.cost == pytest.approx(base.cost, rel=1e-6)
    np.testing.assert_allclose(sol.momentum, base.momentum, atol=1e-6 * iss12.h_max)
