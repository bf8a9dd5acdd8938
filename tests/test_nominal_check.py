"""A loaded nominal against its scenario (zpm.nominal.check), and the formulation names."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from zpm import errors, scenario
from zpm.nominal import Solution, solve
from zpm.nominal.check import check_nominal, load_nominal, nominal_file
from zpm.nominal.model import FORMULATIONS, canonical_formulation
from zpm.nominal.solution import NominalError


@pytest.fixture(scope="module")
def small12(iss12: scenario.Scenario) -> Solution:
    """A fast, coarse 12A.1 nominal: the checks do not depend on the order."""
    return solve(iss12, "inequality", order=12)


@pytest.fixture
def saved(small12: Solution, tmp_path: Path) -> Path:
    small12.save(tmp_path / "nominal.json")
    return tmp_path


def test_formulation_names_and_the_old_alias() -> None:
    assert FORMULATIONS == ("inequality", "slack")
    assert canonical_formulation("inequality") == "inequality"
    assert canonical_formulation("zpm") == "inequality"  # the name before the rename
    assert canonical_formulation("slack") == "slack"
    with pytest.raises(ValueError, match="'inequality', 'slack', 'zpm'"):
        canonical_formulation("qp")


def test_solve_accepts_the_old_name_and_answers_with_the_canonical_one(
    iss12: scenario.Scenario, small12: Solution
) -> None:
    old = solve(iss12, "zpm", order=12)
    assert old.formulation == small12.formulation == "inequality"
    np.testing.assert_allclose(old.states, small12.states, rtol=0, atol=1e-9 * small12.h_max)


def test_nominal_file_is_the_file_or_the_directory_entry(saved: Path, tmp_path: Path) -> None:
    assert nominal_file(saved) == saved / "nominal.json"
    assert nominal_file(saved / "nominal.json") == saved / "nominal.json"
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(NominalError, match="no nominal.json in this directory") as err:
        nominal_file(empty)
    assert err.value.reason == errors.SOLVE_FIRST
    with pytest.raises(NominalError, match="no such nominal directory or file") as err:
        nominal_file(tmp_path / "absent")
    assert err.value.reason is None


def test_load_nominal_round_trips_a_matching_nominal(
    saved: Path, iss12: scenario.Scenario, small12: Solution
) -> None:
    sol, file = load_nominal(saved, iss12)
    assert file == saved / "nominal.json"
    assert (sol.formulation, sol.order) == ("inequality", 12)
    np.testing.assert_array_equal(sol.states, small12.states)


def test_an_old_nominal_json_named_zpm_loads_as_inequality(
    saved: Path, iss12: scenario.Scenario
) -> None:
    data = json.loads((saved / "nominal.json").read_text())
    assert data["formulation"] == "inequality"
    data["formulation"] = "zpm"  # as written before the rename
    (saved / "nominal.json").write_text(json.dumps(data))
    sol, _ = load_nominal(saved, iss12)
    assert sol.formulation == "inequality"


@pytest.mark.parametrize(
    ("edit", "match", "reason"),
    [
        (lambda d: d.pop("states"), "missing key 'states'", errors.RESOLVE),
        (lambda d: d.update(format_version=99), "format_version must be 1", errors.STALE),
        (lambda d: d.update(status="Infeasible_Problem_Detected"), "failed solve", None),
    ],
    ids=["missing-key", "format-version", "failed-solve"],
)
def test_load_nominal_refuses_a_file_that_is_not_a_usable_nominal(
    saved: Path, iss12: scenario.Scenario, edit: object, match: str, reason: str | None
) -> None:
    data = json.loads((saved / "nominal.json").read_text())
    edit(data)  # type: ignore[operator]
    (saved / "nominal.json").write_text(json.dumps(data))
    with pytest.raises(NominalError, match=match) as err:
        load_nominal(saved, iss12)
    assert err.value.reason == reason


def test_check_nominal_refuses_another_scenarios_nominal(
    small12: Solution, iss13: scenario.Scenario
) -> None:
    with pytest.raises(
        NominalError, match="solves scenario 'iss-12a1-yaw90', not 'iss-13a1-recovery'"
    ) as err:
        check_nominal(small12, iss13, "here")
    assert err.value.reason == errors.OTHER_SCENARIO


def test_check_nominal_refuses_malformed_arrays(
    small12: Solution, iss12: scenario.Scenario
) -> None:
    short = dataclasses.replace(small12, times=small12.times[:-1])
    with pytest.raises(NominalError, match="array shapes do not match"):
        check_nominal(short, iss12, "here")
    states = small12.states.copy()
    states[3, 0] = np.nan
    with pytest.raises(NominalError, match="non-finite"):
        check_nominal(dataclasses.replace(small12, states=states), iss12, "here")
    with pytest.raises(NominalError, match="array shapes"):  # Z nominal with S's slack column
        check_nominal(dataclasses.replace(small12, formulation="slack"), iss12, "here")


def test_check_nominal_refuses_a_nominal_of_an_edited_scenario(
    small12: Solution, iss12: scenario.Scenario
) -> None:
    longer = dataclasses.replace(iss12, tf=iss12.tf + 100.0)
    with pytest.raises(NominalError, match="nominal has tf") as err:
        check_nominal(small12, longer, "here")
    assert err.value.reason == errors.RESOLVE
    start = dataclasses.replace(
        iss12, initial=dataclasses.replace(iss12.initial, momentum=iss12.initial.momentum + 500.0)
    )
    with pytest.raises(NominalError, match="initial state differs") as err:
        check_nominal(small12, start, "here")
    assert err.value.reason == errors.STALE
    check_nominal(small12, iss12, "here")  # and the scenario itself passes
