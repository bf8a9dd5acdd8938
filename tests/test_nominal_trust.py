"""A nominal read back is verified like a fresh solve, and checked against the scenario flown.

zpm.nominal.check.check_nominal_for is the one check: every load (library and CLI) and the
entries of zpm.fly, zpm.fly_guided, zpm.build_context and zpm.run_study call it;
zpm.solve refuses a warm start of another scenario or formulation before building an NLP.
The collocation defects it recomputes are checked against the NLP's own constraint function.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from helpers import assert_one_line_error, zpm_here

import zpm as api
from zpm import errors, scenario
from zpm.campaign.perturbations import CampaignError
from zpm.nominal import Solution, problem, verify
from zpm.nominal.check import check_nominal_for, check_warm_start, load_nominal
from zpm.nominal.solution import NominalError

ISS12 = "iss-12a1-yaw90"
FRESH = ["nominal12_z", "nominal12_s", "nominal13_z", "nominal13_s"]


def _scenario_of(sol: Solution, request: pytest.FixtureRequest) -> scenario.Scenario:
    return request.getfixturevalue("iss12" if sol.scenario_name == ISS12 else "iss13")


@pytest.mark.parametrize("fixture", FRESH)
def test_a_fresh_solve_passes_and_its_defects_are_far_below_the_tolerance(
    fixture: str, request: pytest.FixtureRequest, tmp_path: Path
) -> None:
    sol: Solution = request.getfixturevalue(fixture)
    s = _scenario_of(sol, request)
    check_nominal_for(s, sol)
    # measured 4e-14 .. 4e-12 (verify's docstring): the tolerance keeps 1e3 of margin at least
    assert verify.collocation_defects(s, sol).max() < 1e-3 * verify.DEFECT_TOL
    sol.save(tmp_path / "nominal.json")
    back, file = load_nominal(tmp_path, s)
    assert file == tmp_path / "nominal.json"
    np.testing.assert_array_equal(back.controls, sol.controls)


def _nlp_defects(s: scenario.Scenario, sol: Solution, states: Any, controls: Any) -> Any:
    """(K, n) defect rows of the NLP's own constraint function at these node values."""
    f = sol.formulation
    tr = problem._transcription_for(s, f, sol.grid)  # the cached NLP the solve used
    # its oracle (x, p) -> (f, g) (private: this test checks the recomputation)
    g = tr._functions.oracle.factory("g", ["x", "p"], ["g"])
    sc = problem.scales_for(s)
    assert sol.nlp is not None
    z = np.array(sol.nlp.primal)
    k, n = sol.states.shape
    m = sol.controls.shape[1]
    z[: n * k] = (states / sc.state(f)).ravel()
    z[n * k : (n + m) * k] = (controls / sc.control(f)).ravel()
    half_t = 0.5 * (s.tf - s.t0) / sc.time
    p = np.append(problem.scaled_parameters(s, f), half_t)
    return np.abs(np.asarray(g(z, p)).ravel()[: n * k].reshape(k, n))


@pytest.mark.parametrize("fixture", ["nominal12_z", "nominal12_s"])
def test_the_recomputed_defects_are_the_nlps_constraint_rows(
    fixture: str, request: pytest.FixtureRequest, iss12: scenario.Scenario
) -> None:
    sol: Solution = request.getfixturevalue(fixture)
    rng = np.random.default_rng(3)
    states = sol.states * (1.0 + 1e-3 * rng.standard_normal(sol.states.shape))
    controls = sol.controls * (1.0 + 1e-2 * rng.standard_normal(sol.controls.shape))
    edited = dataclasses.replace(sol, states=states, controls=controls)
    mine = verify.collocation_defects(iss12, edited)
    theirs = _nlp_defects(iss12, sol, states, controls)
    assert mine.max() > 1e-4  # the edit is seen, far above the tolerance
    np.testing.assert_allclose(mine, theirs, rtol=1e-9, atol=1e-13)


# ---------------------------------------------------------------------------------------
# tampered files, each refused naming the condition it breaks


def _slack_drift(d: dict[str, Any]) -> None:
    """a += c (t − t0) and u_a += c: the defects hold (D is exact on a line), g = 0 does not."""
    t0, tf, h_max = d["t0"], d["tf"], d["h_max"]
    c = 0.5 * h_max / (tf - t0)
    for t, x, u in zip(d["times"], d["states"], d["controls"], strict=True):
        x[10] += c * (t - t0)
        u[3] += c


def _scale_controls(d: dict[str, Any]) -> None:
    d["controls"] = [[100.0 * v for v in row] for row in d["controls"]]


def _triple_interior_momentum(d: dict[str, Any]) -> None:
    for row in d["states"][1:-1]:
        row[3:6] = [3.0 * v for v in row[3:6]]


def _swap_boundary_states(d: dict[str, Any]) -> None:
    d["states"][0], d["states"][-1] = d["states"][-1], d["states"][0]


def _drop_costate_column(d: dict[str, Any]) -> None:
    d["costates"] = [row[:-1] for row in d["costates"]]


def _nan_state(d: dict[str, Any]) -> None:
    d["states"][7][4] = float("nan")  # json writes NaN, which Python's json reads back


TAMPERINGS = [
    pytest.param(_scale_controls, r"collocation defect \S+ at node \d+ \(state \w+\) exceeds 1e-05",
                 errors.RESOLVE, id="controls-x100"),
    pytest.param(_triple_interior_momentum, r"collocation defect \S+ at node \d+", errors.RESOLVE,
                 id="momentum-x3"),
    pytest.param(_swap_boundary_states, "initial state differs", errors.STALE, id="swapped-ends"),
    pytest.param(_slack_drift, r"slack invariant g = \|h\|\^2 - h_max\^2 \+ a\^2/2 = 0",
                 errors.RESOLVE, id="slack-broken"),
    pytest.param(_drop_costate_column, r"costates has shape \(25, 10\), expected \(25, 11\)",
                 errors.RESOLVE, id="costate-shape"),
    pytest.param(_nan_state, "states holds non-finite values", errors.RESOLVE, id="nan"),
]  # fmt: skip


def _write(sol: Solution, where: Path, edit: Callable[[dict[str, Any]], None] | None) -> Path:
    d = sol.to_json_dict()
    if edit is not None:
        edit(d)
    where.mkdir(parents=True, exist_ok=True)
    (where / "nominal.json").write_text(json.dumps(d))
    return where


@pytest.mark.parametrize(("edit", "match", "reason"), TAMPERINGS)
def test_a_tampered_file_is_refused_naming_the_condition(
    nominal12_s: Solution,
    iss12: scenario.Scenario,
    tmp_path: Path,
    edit: Callable[[dict[str, Any]], None],
    match: str,
    reason: str,
) -> None:
    folder = _write(nominal12_s, tmp_path / "n", edit)
    with pytest.raises(NominalError, match=match) as err:
        load_nominal(folder, iss12)
    message = str(err.value)
    assert message.startswith(f"{folder / 'nominal.json'}: ") and "\n" not in message
    assert err.value.reason == reason


def test_the_slack_drift_keeps_the_defects_so_the_invariant_check_is_what_refuses_it(
    nominal12_s: Solution, iss12: scenario.Scenario
) -> None:
    d = nominal12_s.to_json_dict()
    _slack_drift(d)
    drifted = Solution.from_json_dict(d)
    assert verify.collocation_defects(iss12, drifted).max() < 1e-3 * verify.DEFECT_TOL
    assert any("slack invariant" in v for v in verify.violations(iss12, drifted))


def test_another_scenarios_file_is_refused_even_renamed(
    nominal13_s: Solution, iss12: scenario.Scenario, iss13: scenario.Scenario, tmp_path: Path
) -> None:
    folder = _write(nominal13_s, tmp_path / "other", None)
    with pytest.raises(NominalError, match="solves scenario 'iss-13a1-recovery'") as err:
        load_nominal(folder, iss12)
    assert err.value.reason == errors.OTHER_SCENARIO
    renamed = _write(nominal13_s, tmp_path / "renamed", lambda d: d.update(scenario=ISS12))
    with pytest.raises(NominalError, match="nominal has (tf|h_max)"):
        load_nominal(renamed, iss12)
    load_nominal(folder, iss13)  # and with its own scenario it loads


def test_the_defects_fingerprint_the_inertia(
    nominal12_s: Solution, iss12: scenario.Scenario
) -> None:
    inertia = np.array(iss12.inertia)
    inertia[0, 0] *= 1.001  # the same scenario with J_xx edited by 0.1 %
    edited = dataclasses.replace(iss12, inertia=inertia)
    with pytest.raises(NominalError, match=r"collocation defect \S+ at node \d+ \(state omega_x\)"):
        check_nominal_for(edited, nominal12_s)


def test_a_multi_segment_nominal_with_edited_controls_is_refused(
    nominal13_z: Solution, iss13: scenario.Scenario
) -> None:
    assert nominal13_z.segments > 1
    controls = nominal13_z.controls.copy()
    controls[37] *= 1.01  # one interior node of one segment, by 1 %
    edited = dataclasses.replace(nominal13_z, controls=controls)
    with pytest.raises(NominalError, match=r"collocation defect \S+ at node 37 \(state omega"):
        check_nominal_for(iss13, edited)


# ---------------------------------------------------------------------------------------
# the small ones of issue 17 item 8: each named, each on the file


def _nested(depth: int) -> str:
    return "[" * depth + "]" * depth


FILE_FIELDS = [
    pytest.param(lambda d: d.update(states=json.loads(_nested(200))),
                 "field states must be an array of numbers", id="nested-array"),
    pytest.param(lambda d: d.update(formulation="SLACK"),
                 "field formulation must be one of 'inequality', 'slack', 'zpm', got \"SLACK\"",
                 id="formulation-case"),
    pytest.param(lambda d: d.update(format_version=True),
                 "format_version must be 1 (an integer), got true", id="version-true"),
    pytest.param(lambda d: d.update(format_version=1.0),
                 "format_version must be 1 (an integer), got 1.0", id="version-float"),
    pytest.param(lambda d: d.update(order=24.0), "field order must be an integer",
                 id="order-float"),
    pytest.param(lambda d: d.update(states=[["1"] * 11] * 25),
                 "field states must be an array of numbers", id="strings"),
    pytest.param(lambda d: d.update(segments=[True] * 24),
                 "field segments must be a list", id="segments-bools"),
]  # fmt: skip


@pytest.mark.parametrize(("edit", "expected"), FILE_FIELDS)
def test_a_bad_field_is_named(
    nominal12_s: Solution,
    iss12: scenario.Scenario,
    tmp_path: Path,
    edit: Callable[[dict[str, Any]], None],
    expected: str,
) -> None:
    folder = _write(nominal12_s, tmp_path / "n", edit)
    with pytest.raises(NominalError) as err:
        load_nominal(folder, iss12)
    assert str(err.value) == str(err.value).strip() and "\n" not in str(err.value)
    assert str(err.value).startswith(f"{folder / 'nominal.json'}: ")
    assert expected in str(err.value)


def test_a_deeply_nested_file_names_the_file(iss12: scenario.Scenario, tmp_path: Path) -> None:
    file = tmp_path / "nominal.json"
    file.write_text(_nested(100_000))
    with pytest.raises(NominalError, match="nested too deeply") as err:
        load_nominal(tmp_path, iss12)
    assert str(err.value).startswith(f"{file}: ")
    assert err.value.reason == errors.RESOLVE


# ---------------------------------------------------------------------------------------
# the command line: exit 2, one line naming the file and the condition

CLI_CASES = [
    pytest.param(_scale_controls, "collocation defect", id="controls-x100"),
    pytest.param(_triple_interior_momentum, "collocation defect", id="momentum-x3"),
    pytest.param(lambda d: d.update(formulation="SLACK"), "field formulation must be one of",
                 id="formulation-case"),
    pytest.param(lambda d: d.update(format_version=True), "format_version", id="version-true"),
    pytest.param(_nested(100_000), "nested too deeply", id="nested"),
]  # fmt: skip


@pytest.mark.parametrize(("edit", "expected"), CLI_CASES)
def test_the_cli_refuses_a_tampered_nominal_with_exit_2(
    nominal12_s: Solution, tmp_path: Path, edit: object, expected: str
) -> None:
    folder = tmp_path / "n"
    if isinstance(edit, str):
        folder.mkdir()
        (folder / "nominal.json").write_text(edit)
    else:
        _write(nominal12_s, folder, edit)  # type: ignore[arg-type]
    out = tmp_path / "flight"
    proc = zpm_here(
        "simulate", ISS12, "--guidance", "bounded", "--nominal", folder, "--out", out,
        cwd=tmp_path,
    )  # fmt: skip
    line = assert_one_line_error(proc, 2)
    assert f"{folder / 'nominal.json'}: " in line and expected in line
    assert not out.exists()


# ---------------------------------------------------------------------------------------
# the library: another scenario's nominal is refused at the entry, before any work


def _refused_quickly(call: Callable[[], object], error: type[Exception], match: str) -> None:
    t = time.perf_counter()
    with pytest.raises(error, match=match):
        call()
    assert time.perf_counter() - t < 1.0  # a check, not a flight, solve or campaign


def test_the_library_refuses_another_scenarios_nominal_at_the_entry(
    nominal12_s: Solution,
    iss13: scenario.Scenario,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    def never(*_: object, **__: object) -> None:
        raise AssertionError("work started before the nominal was checked")

    # guidance first: importing it (and zpm.correction.reference) after the plant is
    # patched would leave `never` in reference for every later test of the process
    monkeypatch.setattr("zpm.correction.guidance.simulate", never)
    monkeypatch.setattr("zpm.plant.single.simulate", never)
    other = "solves scenario 'iss-12a1-yaw90', not 'iss-13a1-recovery'"
    _refused_quickly(lambda: api.fly(iss13, nominal12_s), NominalError, other)
    _refused_quickly(lambda: api.fly_guided(iss13, nominal12_s), NominalError, other)
    _refused_quickly(
        lambda: api.build_context(iss13, nominal12_s, "attitude", 0), CampaignError, other
    )
    study = tmp_path / "study"
    _refused_quickly(lambda: api.run_study(iss13, study, nominal=nominal12_s), NominalError, other)
    assert not study.exists()


def test_a_study_needs_a_slack_nominal_before_it_starts(
    nominal12_z: Solution, iss12: scenario.Scenario, tmp_path: Path
) -> None:
    study = tmp_path / "study"
    # the study's argument check (zpm.study.check_study_arguments) refuses it first
    with pytest.raises(api.ZpmError, match="formulation 'inequality'.*'slack'"):
        api.run_study(iss12, study, nominal=nominal12_z)
    assert not study.exists()


def test_fly_refuses_a_tampered_nominal_loaded_without_its_scenario(
    nominal12_s: Solution, iss12: scenario.Scenario, tmp_path: Path
) -> None:
    folder = _write(nominal12_s, tmp_path / "n", _scale_controls)
    loaded = Solution.load(folder / "nominal.json")  # the file's own shapes are fine
    with pytest.raises(NominalError, match="collocation defect .* not a solution of scenario"):
        api.fly(iss12, loaded)


# ---------------------------------------------------------------------------------------
# warm starts


def test_a_warm_start_of_another_scenario_is_refused_before_any_nlp(
    nominal12_s: Solution, iss13: scenario.Scenario, monkeypatch: pytest.MonkeyPatch
) -> None:
    def never(*_: object, **__: object) -> None:
        raise AssertionError("an NLP was built for an incompatible warm start")

    monkeypatch.setattr(problem, "_transcription_for", never)
    _refused_quickly(
        lambda: api.solve(iss13, "slack", warm_start=nominal12_s),
        NominalError,
        "warm_start: solves scenario 'iss-12a1-yaw90', not 'iss-13a1-recovery'",
    )
    with pytest.raises(NominalError, match="warm_start: is formulation 'slack' but 'inequality'"):
        api.solve(iss13, "inequality", warm_start=nominal12_s)


def test_what_a_compatible_warm_start_is(nominal12_s: Solution, iss12: scenario.Scenario) -> None:
    tail = dataclasses.replace(iss12, t0=2000.0)  # re-optimisation: a later t0 is compatible
    check_warm_start(tail, "slack", nominal12_s)
    check_warm_start(dataclasses.replace(iss12, h_max=9000.0), "slack", nominal12_s)
    later = dataclasses.replace(iss12, t0=iss12.tf + 10.0, tf=iss12.tf + 20.0)
    with pytest.raises(NominalError, match="does not overlap"):
        check_warm_start(later, "slack", nominal12_s)
    states = nominal12_s.states.copy()
    states[2, 0] = np.inf
    with pytest.raises(NominalError, match="warm_start: malformed solution: states holds non"):
        check_warm_start(iss12, "slack", dataclasses.replace(nominal12_s, states=states))
    with pytest.raises(NominalError, match="warm_start must be a zpm.nominal.Solution"):
        check_warm_start(iss12, "slack", "nominal.json")  # type: ignore[arg-type]
