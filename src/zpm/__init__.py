"""zpm: zero-propellant maneuvers for CMG-controlled spacecraft.

The data flows one way: a :class:`Scenario` is turned into a nominal optimal
maneuver (:func:`solve` → :class:`Solution`), which is flown in a nonlinear
plant under a PD attitude controller fed time-tagged commands, open loop
(:func:`fly`) or with real-time corrections (:func:`fly_guided`); campaigns
(:func:`build_context`, :func:`run_campaign`) and the corrected study
(:func:`run_study`) fly many perturbed copies of it.  The mathematics and
the equation tags cited in the code, such as (D1), are in ``docs/method.md``.

The public API is this module's ``__all__``::

    import zpm

    s = zpm.load_scenario("iss-12a1-yaw90")
    sol = zpm.solve(s)                    # formulation Z ("inequality") at the scenario's order
    print(zpm.fly(s, sol).peak_momentum)  # open-loop flight, ft·lbf·s

Every error zpm raises derives from :class:`ZpmError` (and from ``ValueError`` for
bad input, ``RuntimeError`` for a solver or executor that failed); every public call
checks its arguments first and refuses a bad one with a one-line message naming it.

Every name is imported on first use (PEP 562), so ``import zpm`` stays fast
and does not load CasADi or matplotlib; the command line relies on that.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from zpm._version import __version__

#: Public name → (module, attribute) where it is defined today.
_EXPORTS: dict[str, tuple[str, str]] = {
    # scenarios
    "Scenario": ("zpm.scenario", "Scenario"),
    "BoundaryState": ("zpm.scenario", "BoundaryState"),
    "load_scenario": ("zpm.scenario", "load"),
    "loads_scenario": ("zpm.scenario", "loads"),
    "scenario_to_toml": ("zpm.scenario", "to_toml"),
    "builtin_scenarios": ("zpm.scenario", "builtins"),
    # nominal
    "solve": ("zpm.nominal.problem", "solve"),
    "Solution": ("zpm.nominal.solution", "Solution"),
    # flights
    "fly": ("zpm.nominal.flight", "fly"),
    "SimulationResult": ("zpm.plant.single", "SimulationResult"),
    "PlantModel": ("zpm.dynamics", "PlantModel"),
    "Perturbation": ("zpm.plant.perturbation", "Perturbation"),
    "fly_guided": ("zpm.correction.guidance", "fly_guided"),
    "GuidedFlight": ("zpm.correction.guidance", "GuidedFlight"),
    # campaigns and studies
    "build_context": ("zpm.campaign.runner", "build_context"),
    "run_campaign": ("zpm.campaign.runner", "run_campaign"),
    "CampaignResult": ("zpm.campaign.runner", "CampaignResult"),
    "run_study": ("zpm.study", "run_study"),
    "StudyResult": ("zpm.study", "StudyResult"),
    # recoverability (the oracle)
    "recoverable": ("zpm.oracle", "recoverable"),
    "Recoverability": ("zpm.oracle", "Recoverability"),
    # errors: every one derives from ZpmError (and ValueError or RuntimeError)
    "ZpmError": ("zpm.errors", "ZpmError"),
    "ValidationError": ("zpm.validation", "ValidationError"),
    "ScenarioError": ("zpm.scenario", "ScenarioError"),
    "NominalError": ("zpm.nominal.solution", "NominalError"),
    "ConvergenceError": ("zpm.nominal.transcription", "ConvergenceError"),
    "CorrectionError": ("zpm.correction.laws", "CorrectionError"),
    "CampaignError": ("zpm.campaign.perturbations", "CampaignError"),
    "ExecutorError": ("zpm.campaign.executors", "ExecutorError"),
    "OutputError": ("zpm.outputs", "OutputError"),
    "OutputLockedError": ("zpm.locking", "OutputLockedError"),
    "WriteError": ("zpm.outputs", "WriteError"),
    "SensorError": ("zpm.sensors", "SensorError"),
    "ModeError": ("zpm.modes", "ModeError"),
    "CommandTableError": ("zpm.command_table", "CommandTableError"),
}

__all__ = [
    "__version__",
    "Scenario",
    "BoundaryState",
    "load_scenario",
    "loads_scenario",
    "scenario_to_toml",
    "builtin_scenarios",
    "solve",
    "Solution",
    "fly",
    "SimulationResult",
    "PlantModel",
    "Perturbation",
    "fly_guided",
    "GuidedFlight",
    "build_context",
    "run_campaign",
    "CampaignResult",
    "run_study",
    "StudyResult",
    "recoverable",
    "Recoverability",
    "ZpmError",
    "ValidationError",
    "ScenarioError",
    "NominalError",
    "ConvergenceError",
    "CorrectionError",
    "CampaignError",
    "ExecutorError",
    "OutputError",
    "OutputLockedError",
    "WriteError",
    "SensorError",
    "ModeError",
    "CommandTableError",
]

if TYPE_CHECKING:
    from zpm.campaign.executors import ExecutorError
    from zpm.campaign.perturbations import CampaignError
    from zpm.campaign.runner import CampaignResult, build_context, run_campaign
    from zpm.command_table import CommandTableError
    from zpm.correction.guidance import GuidedFlight, fly_guided
    from zpm.correction.laws import CorrectionError
    from zpm.dynamics import PlantModel
    from zpm.errors import ZpmError
    from zpm.locking import OutputLockedError
    from zpm.modes import ModeError
    from zpm.nominal.flight import fly
    from zpm.nominal.problem import solve
    from zpm.nominal.solution import NominalError, Solution
    from zpm.nominal.transcription import ConvergenceError
    from zpm.oracle import Recoverability, recoverable
    from zpm.outputs import OutputError, WriteError
    from zpm.plant.perturbation import Perturbation
    from zpm.plant.single import SimulationResult
    from zpm.scenario import BoundaryState, Scenario, ScenarioError
    from zpm.scenario import builtins as builtin_scenarios
    from zpm.scenario import load as load_scenario
    from zpm.scenario import loads as loads_scenario
    from zpm.scenario import to_toml as scenario_to_toml
    from zpm.sensors import SensorError
    from zpm.study import StudyResult, run_study
    from zpm.validation import ValidationError


def __getattr__(name: str) -> Any:
    """Import a public name on first access and keep it (PEP 562)."""
    try:
        module, attr = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module 'zpm' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), attr)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
