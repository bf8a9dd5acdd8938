"""Perturbation factors and reproducible sampling (docs/method.md §8).

Every sample is drawn from its own generator, seeded by ``(scenario,
factor, seed, index)`` through NumPy's ``SeedSequence`` spawn keys, so a
sample is the same whatever chunk, worker or executor draws it, and any
one sample can be regenerated alone.

Factors and their ranges (half-widths of independent uniform draws per axis):

=========  =======================================  ===================
factor     perturbs                                 range keys (units)
=========  =======================================  ===================
attitude   initial Euler angles (added, docs/method.md §8)    ``attitude_deg``
rate       initial body rate                        ``rate_mdeg_s``
momentum   initial CMG momentum                     ``momentum``
window     attitude and rate together (coupled)     ``attitude_deg``, ``rate_mdeg_s``
inertia    plant inertia, each element relative     ``inertia_frac``
           (redrawn until realisable, see below)
bias       constant disturbance torque, per axis    ``bias_torque``
=========  =======================================  ===================

The single-factor draws are independent uniform per axis (docs/method.md §8).  A
window campaign maps success over the *magnitudes* of the attitude and rate
errors, so it draws each error with a uniformly random direction and a
magnitude uniform in ``[0, range]`` (the range is then the radius): per-axis
cube draws would leave the small-magnitude corner of the map, where the
window lies, almost empty, and a window bounded by missing samples instead
of by failures.

The inertia factor draws each of the six independent elements of the plant
inertia as ``J_ij (1 + r_ij)`` with ``r_ij`` uniform in ``±inertia_frac``, and keeps
the draw only if the plant is a body that can exist: the scenario loader's own
realisability test (:func:`zpm.scenario.checks.inertia_problem`: symmetric, positive
definite, principal moments with ``I1 + I2 ≥ I3``).  Otherwise it draws again from
the *same* per-sample generator, at most :data:`MAX_INERTIA_DRAWS` times, then
raises :class:`CampaignError`.  Element-wise draws break the triangle inequality
when the range is wide (seed 0, ±10 %: 12A.1 samples 100 and 129, 13A.1 samples 56,
112 and 173 of 250; ±20 %: 14 to 16 % of the draws).  Rejection, rather than perturbing
principal moments and axes, keeps every draw that was realisable bit for bit (at
±5 % all 250 of both scenarios), keeps ``inertia_frac`` the largest relative element
change (every ``|r_ij| ≤ inertia_frac``), and makes the distribution the old one
restricted to realisable vehicles: uniform over the realisable part of the box.
A sample's draw stays a function of ``(scenario, factor, seed, index)`` alone.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from zpm.errors import CampaignError
from zpm.scenario.checks import inertia_problem
from zpm.types import FloatArray

FACTORS = ("attitude", "rate", "momentum", "window", "inertia", "bias")

#: Which range keys each factor uses.
FACTOR_RANGES: dict[str, tuple[str, ...]] = {
    "attitude": ("attitude_deg",),
    "rate": ("rate_mdeg_s",),
    "momentum": ("momentum",),
    "window": ("attitude_deg", "rate_mdeg_s"),
    "inertia": ("inertia_frac",),
    "bias": ("bias_torque",),
}

#: docs/method.md §8 reference ranges; the window and model-error ranges are zpm's defaults
#: (inertia ±5 % of each element, bias ±0.5 torque units per axis).
DEFAULT_RANGES: dict[str, float] = {
    "attitude_deg": 4.0,
    "rate_mdeg_s": 7.0,
    "momentum": 3000.0,
    "inertia_frac": 0.05,
    "bias_torque": 0.5,
}

RANGE_UNITS: dict[str, str] = {
    "attitude_deg": "deg",
    "rate_mdeg_s": "mdeg/s",
    "momentum": "momentum unit",
    "inertia_frac": "fraction of each inertia element",
    "bias_torque": "torque unit",
}


#: Draws of one sample's plant inertia before giving up: all 64 fail with probability < 1e-19.
#: Measured: docs/experiments/2026-12-22-tuned-constants.md#max_inertia_draws.
MAX_INERTIA_DRAWS = 64


@dataclass(frozen=True)
class Perturbations:
    """Perturbations of ``n`` samples (rows), in physical units.

    attitude_rad : (n, 3) added to the initial (roll, pitch, yaw)
    rate : (n, 3) rad/s added to the initial body rate
    momentum : (n, 3) added to the initial CMG momentum
    inertia_error : (n, 3, 3) symmetric, added to the plant inertia
    bias_torque : (n, 3) constant disturbance torque on the plant
    """

    index: NDArray[np.int64]
    attitude_rad: FloatArray
    rate: FloatArray
    momentum: FloatArray
    inertia_error: FloatArray
    bias_torque: FloatArray
    extra: dict[str, FloatArray] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.index.size)


def validate_ranges(factor: str, ranges: dict[str, float] | None) -> dict[str, float]:
    """The ranges a factor uses, defaults filled in; raises :class:`CampaignError`."""
    if factor not in FACTORS:
        raise CampaignError(f"factor: unknown factor {factor!r}; use one of {', '.join(FACTORS)}")
    given = dict(ranges or {})
    allowed = FACTOR_RANGES[factor]
    for key in given:
        if key not in allowed:
            raise CampaignError(
                f"range: {key!r} does not apply to factor {factor!r}; it takes {', '.join(allowed)}"
            )
    out = {key: float(given.get(key, DEFAULT_RANGES[key])) for key in allowed}
    for key, value in out.items():
        if not np.isfinite(value) or value <= 0.0:
            raise CampaignError(
                f"range: {key} must be a positive finite half-width "
                f"({RANGE_UNITS[key]}), got {value}"
            )
    if factor == "inertia" and out["inertia_frac"] >= 0.5:
        raise CampaignError("range: inertia_frac must be below 0.5 (a fraction of each element)")
    return out


def _stream_key(scenario: str, factor: str) -> int:
    return zlib.crc32(f"{scenario}/{factor}".encode())


def _uniform_magnitude(rng: np.random.Generator, radius: float) -> FloatArray:
    """A 3-vector with uniformly random direction and magnitude uniform in [0, radius]."""
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    return np.asarray(direction * rng.uniform(0.0, radius), dtype=float)


#: ``r[_SYMMETRIC]`` is the symmetric 3×3 matrix of the six numbers ``r`` drawn for the
#: upper triangle row by row (xx, xy, xz, yy, yz, zz), as ``np.triu_indices(3)`` orders it.
_SYMMETRIC = np.array([[0, 1, 2], [1, 3, 4], [2, 4, 5]])


def _inertia_error(
    rng: np.random.Generator, inertia: FloatArray, frac: float, index: int
) -> FloatArray:
    """A realisable plant inertia error ``J ∘ r`` (``r`` symmetric, ``|r_ij| ≤ frac``).

    Draws ``r`` until ``J + J ∘ r`` passes :func:`~zpm.scenario.checks.inertia_problem`,
    at most :data:`MAX_INERTIA_DRAWS` times; the first draw is what the factor drew
    before it checked realisability, so a realisable first draw is unchanged.
    """
    for _ in range(MAX_INERTIA_DRAWS):
        rel = (rng.uniform(-1.0, 1.0, 6) * frac)[_SYMMETRIC]
        error = rel * inertia
        if inertia_problem(inertia + error) is None:
            return error
    raise CampaignError(
        f"range: inertia_frac = {frac:g} leaves too few physically realisable plant "
        f"inertias: sample {index} drew none in {MAX_INERTIA_DRAWS} attempts (principal "
        "moments must be positive with I1 + I2 >= I3); reduce inertia_frac"
    )


def sample(
    scenario_name: str,
    factor: str,
    seed: int,
    indices: NDArray[np.int64] | range,
    ranges: dict[str, float],
    inertia: FloatArray,
) -> Perturbations:
    """Draw the perturbations of samples ``indices`` (reproducible one by one).

    ``inertia`` is the scenario's (realisable) inertia; the inertia factor's plants
    ``inertia + inertia_error`` are realisable too (module docstring), or
    :class:`CampaignError` is raised.
    """
    idx = np.asarray(indices, dtype=np.int64)
    n = idx.size
    att = np.zeros((n, 3))
    rate = np.zeros((n, 3))
    mom = np.zeros((n, 3))
    dj = np.zeros((n, 3, 3))
    bias = np.zeros((n, 3))
    key = _stream_key(scenario_name, factor)
    j = np.asarray(inertia, dtype=float)
    for row, i in enumerate(idx):
        rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(key, int(i))))
        if factor == "window":
            att[row] = np.radians(_uniform_magnitude(rng, ranges["attitude_deg"]))
            rate[row] = np.radians(_uniform_magnitude(rng, ranges["rate_mdeg_s"]) * 1e-3)
        if factor == "attitude":
            att[row] = np.radians(rng.uniform(-1.0, 1.0, 3) * ranges["attitude_deg"])
        if factor == "rate":
            rate[row] = np.radians(rng.uniform(-1.0, 1.0, 3) * ranges["rate_mdeg_s"] * 1e-3)
        if factor == "momentum":
            mom[row] = rng.uniform(-1.0, 1.0, 3) * ranges["momentum"]
        if factor == "inertia":
            dj[row] = _inertia_error(rng, j, ranges["inertia_frac"], int(i))
        if factor == "bias":
            bias[row] = rng.uniform(-1.0, 1.0, 3) * ranges["bias_torque"]
    return Perturbations(idx, att, rate, mom, dj, bias)
