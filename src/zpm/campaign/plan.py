"""The campaigns of a study, in the order they run, and their sample counts.

What :func:`zpm.study.run_study` flies and what :func:`zpm.campaign.budget.check_study_budget`
prices, below both (docs/campaigns.md "Studies").
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from zpm import modes as registry
from zpm.modes import STUDY_MODES
from zpm.options import DEFAULT_REOPT_SAMPLES, REFERENCE_SAMPLES

if TYPE_CHECKING:
    from zpm.scenario import Scenario


#: The study's modes when none are named: every guidance mode but those flown only when
#: named (:attr:`zpm.modes.Mode.in_study`), open loop first (the reference every mode is
#: judged against); re-optimisation campaigns fly ``reopt_samples`` samples.
GUIDANCE_MODES = STUDY_MODES


@dataclass(frozen=True)
class CampaignSpec:
    """One campaign of the study."""

    key: str  # directory name and JSON key
    factor: str
    guidance: str
    ranges: dict[str, float] | None = None
    label: str = ""


def study_plan(scenario: Scenario, modes: Sequence[str] = GUIDANCE_MODES) -> list[CampaignSpec]:
    """The campaigns of the study, in the order they run."""
    plan: list[CampaignSpec] = []
    c = scenario.campaign
    for factor in ("attitude", "rate", "momentum", "window"):
        for g in modes:
            plan.append(CampaignSpec(f"{factor}-{g}", factor, g, label=factor))
    for frac in (0.05, 0.10):
        for g in modes:
            plan.append(
                CampaignSpec(
                    f"inertia{int(round(frac * 100)):02d}-{g}",
                    "inertia",
                    g,
                    {"inertia_frac": frac},
                    f"inertia ±{frac:.0%}",
                )
            )
    for g in modes:
        plan.append(
            CampaignSpec(f"bias-{g}", "bias", g, {"bias_torque": c.bias_torque}, "bias torque")
        )
    return plan


def campaign_samples(
    spec: CampaignSpec,
    samples: int = REFERENCE_SAMPLES,
    window_samples: int | None = None,
    reopt_samples: int | None = DEFAULT_REOPT_SAMPLES,
) -> int:
    """How many samples the study flies in campaign ``spec`` (the first ones of the draw).

    Window campaigns fly ``window_samples`` (default ``samples``); re-optimisation
    campaigns at most ``reopt_samples`` (``None``: as many as the others).
    """
    n = (window_samples or samples) if spec.factor == "window" else samples
    if registry.get(spec.guidance).per_sample and reopt_samples is not None:
        n = min(n, int(reopt_samples))
    return int(n)


def planned_campaigns(
    scenario: Scenario,
    modes: Sequence[str] = GUIDANCE_MODES,
    samples: int = REFERENCE_SAMPLES,
    window_samples: int | None = None,
    reopt_samples: int | None = DEFAULT_REOPT_SAMPLES,
) -> list[tuple[CampaignSpec, int]]:
    """The study's campaigns in the order they run, each with its sample count."""
    return [
        (spec, campaign_samples(spec, samples, window_samples, reopt_samples))
        for spec in study_plan(scenario, modes)
    ]


__all__ = [
    "GUIDANCE_MODES",
    "CampaignSpec",
    "campaign_samples",
    "planned_campaigns",
    "study_plan",
]
