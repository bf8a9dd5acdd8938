"""The scenario field table (zpm.scenario.schema) is the one description of the format.

It must cover every attribute, agree with the dataclass defaults, drive the
reader's unknown- and missing-key checks and the writer, and be what the key
tables of docs/scenario-format.md say.
"""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from zpm import scenario
from zpm.scenario import schema, schema_doc
from zpm.scenario.schema import FIELDS, OPTIONAL, REQUIRED, SECTIONS

DOC = Path(__file__).resolve().parents[1] / "docs" / "scenario-format.md"


def _doc_text() -> str:
    if not DOC.exists():
        pytest.skip("docs not available")
    return DOC.read_text("utf-8")


def _full() -> scenario.Scenario:
    """A scenario with every optional value set, so that to_toml writes every key."""
    return dataclasses.replace(
        scenario.load("iss-12a1-yaw90"),
        torque_max=200.0,
        peak_weight=1e-4,
        segments=(10, 10),
        breakpoints=(0.4,),
    )


def _keys(data: dict[str, Any], prefix: str = "") -> set[str]:
    out = set()
    for key, value in data.items():
        path = f"{prefix}{key}"
        out |= _keys(value, path + ".") if isinstance(value, dict) else {path}
    return out


def test_doc_key_tables_are_the_schema() -> None:
    assert schema_doc.check_doc(_doc_text()) == []


def test_check_doc_sees_a_drifted_or_missing_table() -> None:
    text = _doc_text()
    drifted = text.replace("| `h_sat` | number | R |", "| `h_sat` | number | `1.0` |")
    assert drifted != text
    assert schema_doc.check_doc(drifted) == [
        "the table of [vehicle] differs from zpm.scenario.schema"
    ]
    marker = "<!-- keys of [orbit] (generated): scripts/update_scenario_doc.py -->\n"
    assert marker in text
    assert schema_doc.check_doc(text.replace(marker, "")) == ["no table for [orbit]"]


def test_update_doc_regenerates_the_tables(tmp_path: Path) -> None:
    text = _doc_text()
    doc = tmp_path / "scenario-format.md"
    doc.write_text(text.replace("| `rate` | number | R |", "| `rate` | integer | R |"), "utf-8")
    assert schema_doc.update_doc(doc) is True
    assert doc.read_text("utf-8") == text
    assert schema_doc.update_doc(doc) is False
    doc.write_text(text.replace("<!-- keys of [solver]", "<!-- (removed) [solver]"), "utf-8")
    with pytest.raises(ValueError, match=r"no key table for \[solver\]"):
        schema_doc.update_doc(doc)


def test_every_scenario_attribute_has_a_toml_path() -> None:
    names = [f.name for f in dataclasses.fields(scenario.Scenario) if f.name != "source"]
    paths = {name: schema.toml_path(name) for name in names}
    assert paths["orbit_rate"] == "orbit.rate"
    assert paths["realtime_perturbation"] == "realtime.perturbation_deg"
    assert paths["initial"] == "maneuver.initial"
    assert len(set(paths.values())) == len(paths)


def test_dataclass_defaults_are_the_schema_defaults() -> None:
    holders = {
        "units": scenario.Units,
        "campaign": scenario.CampaignRanges,
        "": scenario.Scenario,
        "solver": scenario.Scenario,
        "controller": scenario.Scenario,
        "maneuver": scenario.Scenario,
    }
    checked = 0
    for f in FIELDS:
        if f.section not in holders or f.default is REQUIRED:
            continue
        (dc_field,) = [d for d in dataclasses.fields(holders[f.section]) if d.name == f.name]
        if dc_field.default is dataclasses.MISSING:  # required in Python: description, t0
            assert f.name in ("description", "t0")
            continue
        want = None if f.default is OPTIONAL else f.default
        assert dc_field.default == want, f.path
        checked += 1
    assert checked == 4 + 7 + 3 + 3 + 2  # units, campaign, solver, controller, maneuver


def test_to_toml_writes_exactly_the_schema_keys() -> None:
    written = _keys(tomllib.loads(scenario.to_toml(_full())))
    assert written == {f.path for f in FIELDS}
    no_realtime = dataclasses.replace(_full(), realtime_perturbation=None)
    written = _keys(tomllib.loads(scenario.to_toml(no_realtime)))
    assert written == {f.path for f in FIELDS if f.section != "realtime"}


@pytest.mark.parametrize("section", [s.path for s in SECTIONS])
def test_unknown_key_lists_the_schema_keys(section: str) -> None:
    data = tomllib.loads(scenario.to_toml(_full()))
    table = data
    for part in filter(None, section.split(".")):
        table = table[part]
    table["bogus"] = 1.0
    with pytest.raises(scenario.ScenarioError) as err:
        scenario._parse(data, "t.toml")
    field = f"{section}.bogus" if section else "bogus"
    assert err.value.field == field
    assert str(err.value).endswith(f"use one of: {', '.join(schema.allowed_keys(section))}")


@pytest.mark.parametrize(
    "field", [f for f in FIELDS if f.default is REQUIRED], ids=lambda f: f.path
)
def test_missing_required_key_names_it_and_the_fix(field: schema.Field) -> None:
    data = tomllib.loads(scenario.to_toml(_full()))
    table = data
    for part in filter(None, field.section.split(".")):
        table = table[part]
    del table[field.key]
    with pytest.raises(scenario.ScenarioError) as err:
        scenario._parse(data, "t.toml")
    where = f"[{field.section}]" if field.section else "the top level"
    assert str(err.value) == (
        f"t.toml: {field.path}: missing required key; fix: add {field.example} to {where}"
    )


@pytest.mark.parametrize("section", [s for s in SECTIONS if s.path and s.required])
def test_missing_required_section_names_it(section: schema.Section) -> None:
    data = tomllib.loads(scenario.to_toml(_full()))
    table = data
    for part in section.parent.split(".") if section.parent else []:
        table = table[part]
    del table[section.key]
    with pytest.raises(scenario.ScenarioError) as err:
        scenario._parse(data, "t.toml")
    assert err.value.field == section.path
    assert f"missing required section; fix: add {section.example}" in str(err.value)


def test_absent_optional_sections_give_the_defaults() -> None:
    data = tomllib.loads(scenario.to_toml(_full()))
    for section in SECTIONS:
        if section.path and not section.required:
            del data[section.path]
    s = scenario._parse(data, "t.toml")
    assert s.units == scenario.Units()
    assert s.campaign == scenario.CampaignRanges()
    assert (s.nodes, s.segments, s.breakpoints) == (schema.DEFAULT_NODES, None, None)
    assert (s.kp, s.kd, s.command_interval) == (
        schema.DEFAULT_KP,
        schema.DEFAULT_KD,
        schema.DEFAULT_COMMAND_INTERVAL,
    )
    assert s.realtime_perturbation is None


def test_campaign_ranges_one_check_for_file_and_python() -> None:
    """The file reader and CampaignRanges refuse a bad half-width with the same message."""
    text = scenario.to_toml(_full()).replace("inertia_frac = 0.05", "inertia_frac = 0.6")
    with pytest.raises(scenario.ScenarioError) as from_file:
        scenario.loads(text, source="t.toml")
    with pytest.raises(scenario.ScenarioError) as from_python:
        scenario.CampaignRanges(inertia_frac=0.6)
    assert str(from_file.value) == "t.toml: " + str(from_python.value)
    assert from_file.value.field == from_python.value.field == "campaign.inertia_frac"


def test_realtime_perturbation_is_read_in_degrees() -> None:
    s = _full()
    assert s.realtime_perturbation is not None
    np.testing.assert_allclose(np.rad2deg(s.realtime_perturbation), [2.23, -2.48, -2.98])
