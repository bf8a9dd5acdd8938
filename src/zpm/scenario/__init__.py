"""Maneuver scenarios: vehicle, orbit, boundary conditions and controller (docs/method.md §9).

A scenario is a small TOML file (read with the standard library's
:mod:`tomllib`).  Two ISS scenarios are built in (package data under
``zpm/scenarios``): ``iss-12a1-yaw90`` (docs/method.md §9.1) and ``iss-13a1-recovery``
(docs/method.md §9.2).  :func:`load` takes a built-in name or a path, :func:`loads` the
text itself, :func:`to_toml` writes a scenario back (``loads(to_toml(s)) == s``,
except a possible 1-ulp change of the radian ``realtime_perturbation``).

The format is described once, by the field table of :mod:`zpm.scenario.schema`
(every section and key, its type, default, unit and meaning); it drives the
reader and writer (:mod:`zpm.scenario.toml_io`) and the key tables of
``docs/scenario-format.md``, the full reference.  In short::

    name = "iss-12a1-yaw90"      # required; description = "..." optional
    [units]                      # optional labels (the maths is unit-agnostic)
    [vehicle]                    # required: inertia (3x3), h_sat
    [orbit]                      # required: rate (rad/s)
    [maneuver]                   # required: t0, tf, h_max; torque_max, peak_weight optional
    [maneuver.initial]           # required, and [maneuver.final]: euler_deg and/or
                                 # quaternion, omega, momentum
    [solver]                     # optional: nodes, segments, breakpoints
    [controller]                 # optional: kp, kd, command_interval
    [realtime]                   # optional: perturbation_deg
    [campaign]                   # optional: the robustness-campaign half-widths

Attitudes: give ``euler_deg`` or ``quaternion`` or both.  A given quaternion
is authoritative and is normalised (table values are rounded; a norm further
than 0.01 from one is rejected); ``euler_deg`` alone is converted with
:func:`zpm.attitude.from_euler`; when both are given they must agree to
0.05° principal angle.

Every problem raises :class:`ScenarioError` (a :class:`ValueError`) whose
message is one line: the source, the dotted TOML path of the field, what is
wrong and how to fix it.  The same checks run in ``Scenario.__post_init__``
so that :func:`dataclasses.replace` cannot build an invalid scenario.

Internally (the dataclasses) angles are radians; in the file they are
degrees (``euler_deg``, ``perturbation_deg``).  ``Scenario`` objects are
immutable, their arrays read-only; equality and hashing compare the content
and ignore ``source``.

Modules: :mod:`~zpm.scenario.schema` (the format), :mod:`~zpm.scenario.checks`
(errors and value checks), :mod:`~zpm.scenario.model` (the dataclasses),
:mod:`~zpm.scenario.toml_io` (TOML text), :mod:`~zpm.scenario.loading`
(built-ins and files).
"""

from __future__ import annotations

from zpm.scenario.checks import (
    INERTIA_SYMMETRY_RTOL,
    NODES_RANGE,
    QUATERNION_NORM_TOL,
    ScenarioError,
)
from zpm.scenario.loading import (
    MAX_SCENARIO_BYTES,
    builtin_names,
    builtins,
    load,
)
from zpm.scenario.loading import _builtin_dir as _builtin_dir  # the tests read the built-in files
from zpm.scenario.model import (
    MAX_MOMENTUM_TURN,
    MAX_RATE_PRODUCT,
    BoundaryState,
    CampaignRanges,
    Scenario,
    Units,
)
from zpm.scenario.schema import (
    DEFAULT_COMMAND_INTERVAL,
    DEFAULT_KD,
    DEFAULT_KP,
    DEFAULT_NODES,
)
from zpm.scenario.toml_io import EULER_QUATERNION_TOL_DEG, loads, to_toml
from zpm.scenario.toml_io import _parse as _parse  # the docs tests parse TOML fragments

__all__ = [
    "DEFAULT_COMMAND_INTERVAL",
    "DEFAULT_KD",
    "DEFAULT_KP",
    "DEFAULT_NODES",
    "EULER_QUATERNION_TOL_DEG",
    "INERTIA_SYMMETRY_RTOL",
    "MAX_MOMENTUM_TURN",
    "MAX_RATE_PRODUCT",
    "MAX_SCENARIO_BYTES",
    "NODES_RANGE",
    "QUATERNION_NORM_TOL",
    "BoundaryState",
    "CampaignRanges",
    "Scenario",
    "ScenarioError",
    "Units",
    "builtin_names",
    "builtins",
    "load",
    "loads",
    "to_toml",
]
