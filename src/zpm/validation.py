"""The checks every public call and every command makes, in one place.

``zpm simulate``, ``timing``, ``campaign`` and ``study`` and the library calls behind
them (:func:`zpm.fly`, :func:`zpm.fly_guided`, :func:`zpm.solve`, :func:`zpm.run_study`,
:func:`zpm.build_context`) accept the same values through these functions, so that a
value refused by one is refused by all, with the same one-line message, before any work
starts.  Messages name the argument or field (``command_interval``, ``update_interval``,
``kp``, ``x0``, ``order``, ``perturbation.rate_mdeg_s``), never a command-line flag.

The upper bounds on counts keep run time and memory bounded: every command
is one row of the flown command table (7 float64), every update one
correction (a TPBVP solve, or a precomputed gain of ``10 × 7M`` float64 for
the ``M`` commands left), so an interval of 1e-9 s would otherwise ask for
terabytes before failing.  The bounds on states and gains keep the plant
integration finite: a body rate of 1e300 rad/s or a gain of -1 would otherwise
integrate for hours.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from zpm.errors import ReasonedError
from zpm.modes import GUIDANCE, LINEAR_LAWS, OPEN
from zpm.scenario.checks import MAX_COMMANDS, NODES_RANGE, QUATERNION_NORM_TOL, ScenarioError
from zpm.state import MOMENTUM, OMEGA, QUATERNION
from zpm.types import FloatArray

if TYPE_CHECKING:
    from zpm.dynamics import PlantModel
    from zpm.lgl import Mesh
    from zpm.scenario import Scenario

__all__ = [
    "MAX_COMMANDS",
    "MAX_UPDATES",
    "ValidationError",
    "check_command_interval",
    "check_count",
    "check_gains",
    "check_mesh",
    "check_modes",
    "check_nominal",
    "check_order",
    "check_perturbation",
    "check_plant",
    "check_scenario",
    "check_seconds",
    "check_seed",
    "check_solver",
    "check_state",
    "check_step",
    "check_update_interval",
    "check_update_interval_value",
    "check_weights_apply",
    "momentum_limit",
    "rate_limit",
]

#: Most RK4 steps a batched flight may take (a 6000-s maneuver: steps down to 6 ms).
MAX_STEPS = 1_000_000
#: Most guidance updates a flight may have (a 6000-s maneuver: every 6 s or more).
MAX_UPDATES = 1_000
#: How far (relative) an update interval may be from a multiple of the command interval.
MULTIPLE_RTOL = 1e-9
#: A perturbation may be at most this many times what the CMGs can absorb: initial
#: rate h_sat / J_min, initial momentum h_sat.  Beyond it a flight can only tumble,
#: and its integration would take unbounded time.
PERTURBATION_SCALE = 1000.0
#: The TPBVP solver of the linear laws when none is named (:class:`zpm.correction.Corrector`).
DEFAULT_SOLVER = "fast"


class ValidationError(ReasonedError, ValueError):
    """An argument outside what zpm can fly or solve; one line naming the argument.

    ``reason`` (:mod:`zpm.errors`) names the command line's own fix, where it has one
    (an options object's check keeps the reason of the campaign check it ran).
    """


def _is_int(value: object) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_)


def _number(value: object) -> float | None:
    if isinstance(value, bool | np.bool_) or not isinstance(
        value, int | float | np.integer | np.floating
    ):
        return None
    number = float(value)
    return number if math.isfinite(number) else None


def _shown(value: object, limit: int = 60) -> str:
    """``repr(value)`` on one line, cut to ``limit`` characters."""
    text = " ".join(repr(value).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


# ---------------------------------------------------------------------------
# what is flown or solved


def check_scenario(value: object) -> Scenario:
    """``value`` as the :class:`~zpm.scenario.Scenario` a call works on."""
    from zpm.scenario import Scenario

    if not isinstance(value, Scenario):
        raise ValidationError(
            f"scenario: expected a Scenario (from zpm.load_scenario), got "
            f"{type(value).__name__} {_shown(value, 40)}"
        )
    return value


def check_nominal(value: object, name: str = "nominal") -> Any:
    """``value`` as a nominal :class:`~zpm.nominal.Solution` (argument ``name``).

    Typed ``Any``: this module sits below :mod:`zpm.nominal` (whose solve it checks), so
    it names no type of it; the check is by the loaded class.
    """
    # Without zpm.nominal.solution imported no Solution exists; importing it here would
    # load CasADi (about a second) just to refuse a wrong argument.
    module = sys.modules.get("zpm.nominal.solution")
    if module is None or not isinstance(value, module.Solution):
        raise ValidationError(
            f"{name}: expected a nominal Solution (from zpm.solve), got "
            f"{type(value).__name__} {_shown(value, 40)}"
        )
    return value


def check_plant(value: object) -> PlantModel | None:
    """``None`` (the optimiser's own model) or a :class:`~zpm.dynamics.PlantModel`."""
    from zpm.dynamics import PlantModel

    if value is not None and not isinstance(value, PlantModel):
        raise ValidationError(
            f"plant: expected a PlantModel or None, got {type(value).__name__} {_shown(value, 40)}"
        )
    return value


def check_gains(scenario: Scenario, kp: object = None, kd: object = None) -> tuple[float, float]:
    """The PD gains ``(kp, kd)`` (s⁻², s⁻¹) to fly, ``None`` meaning the scenario's.

    Checked as a scenario's ``controller.kp`` and ``controller.kd`` are (by the
    scenario itself, :class:`~zpm.scenario.Scenario`): finite numbers > 0, within
    scale for the maneuver (``sqrt(kp)·T`` and ``kd·T`` at most
    :data:`zpm.scenario.model.MAX_RATE_PRODUCT`).
    """
    if kp is None and kd is None:
        return float(scenario.kp), float(scenario.kd)
    given = {"kp": scenario.kp if kp is None else kp, "kd": scenario.kd if kd is None else kd}
    try:
        # An empty source leaves the message "controller.kp: <problem>; fix: <fix>"
        checked = dataclasses.replace(scenario, **given, source="")  # type: ignore[arg-type]
    except ScenarioError as err:
        name = (err.field or "").rpartition(".")[2]
        text = str(err)
        if name in given and err.field and text.startswith(f"{err.field}: "):
            text = f"{name}: {text[len(err.field) + 2 :]}"
        raise ValidationError(text) from None
    return float(checked.kp), float(checked.kd)


def rate_limit(h_sat: float, inertia: ArrayLike) -> float:
    """The largest body rate a flight may start with (rad/s): :data:`PERTURBATION_SCALE`
    times the rate the CMGs can absorb, ``h_sat / J_min``.
    """
    j_min = float(np.linalg.eigvalsh(np.asarray(inertia, dtype=float)).min())
    return PERTURBATION_SCALE * float(h_sat) / j_min


def momentum_limit(h_sat: float) -> float:
    """The largest CMG momentum a flight may start with: :data:`PERTURBATION_SCALE` h_sat."""
    return PERTURBATION_SCALE * float(h_sat)


def check_state(value: object, scenario: Scenario, name: str = "x0") -> FloatArray:
    """An initial state ``[ω (3), h (3), q (4)]`` of ``scenario``'s vehicle, checked.

    Ten finite numbers; ``q`` (scalar first) within the scenario format's
    tolerance of unit norm (it is normalised when flown); ``|ω|`` and ``|h|`` within
    :func:`rate_limit` and :func:`momentum_limit` (the perturbation bounds of
    :func:`check_perturbation`, on the state itself).  Returns a float64 copy.
    """
    arr = np.asarray(value) if not isinstance(value, str | bytes) else np.asarray([value])
    if arr.dtype == np.bool_ or not (
        np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)
    ):
        raise ValidationError(
            f"{name}: must be 10 numbers [ω (3), h (3), q (4)], got {_shown(value)}"
        )
    if arr.shape != (10,):
        raise ValidationError(
            f"{name}: must be 10 numbers [ω (3), h (3), q (4)], got shape {arr.shape}"
        )
    x = np.array(arr, dtype=float)
    if not np.all(np.isfinite(x)):
        raise ValidationError(f"{name}: must be finite, got {_shown(x.tolist(), 90)}")
    q_norm = _norm(x[QUATERNION])
    if not abs(q_norm - 1.0) <= QUATERNION_NORM_TOL:
        raise ValidationError(
            f"{name}: quaternion x0[6:10] has norm {q_norm:.6g}, more than "
            f"{QUATERNION_NORM_TOL:g} from 1; give a unit quaternion, scalar first"
        )
    rate, rate_max = _norm(x[OMEGA]), rate_limit(scenario.h_sat, scenario.inertia)
    if not rate <= rate_max:
        raise ValidationError(
            f"{name}: body rate norm {rate:.3g} rad/s exceeds {rate_max:.3g} rad/s "
            f"({PERTURBATION_SCALE:g} times the rate the CMGs can absorb, h_sat / J_min)"
        )
    mom, mom_max = _norm(x[MOMENTUM]), momentum_limit(scenario.h_sat)
    if not mom <= mom_max:
        raise ValidationError(
            f"{name}: CMG momentum norm {mom:.3g} exceeds {PERTURBATION_SCALE:g} h_sat "
            f"= {mom_max:.3g}"
        )
    return x


# ---------------------------------------------------------------------------
# the nominal solve


def check_order(value: object, name: str = "order") -> int:
    """An LGL order ``N`` (``N + 1`` nodes) in :data:`zpm.scenario.NODES_RANGE`, the
    bounds of a scenario's ``solver.nodes``.
    """
    lo, hi = NODES_RANGE
    if not _is_int(value) or not lo <= int(value) <= hi:  # type: ignore[call-overload]
        raise ValidationError(
            f"{name}: must be an integer LGL order N in [{lo}, {hi}], got {_shown(value)}"
        )
    return int(value)  # type: ignore[call-overload]


#: LGL orders of one segment of the command-level design (one segment per command hold).
COMMAND_ORDER_RANGE = (2, 30)


def check_command_order(value: object, name: str = "order") -> int:
    """The LGL order of each segment of the command-level design, in
    :data:`COMMAND_ORDER_RANGE` (a short hold needs fewer nodes than a whole maneuver).
    """
    lo, hi = COMMAND_ORDER_RANGE
    if not _is_int(value) or not lo <= int(value) <= hi:  # type: ignore[call-overload]
        raise ValidationError(
            f"{name}: must be an integer LGL order per command segment in [{lo}, {hi}] "
            f"(formulation 'commands'), got {_shown(value)}"
        )
    return int(value)  # type: ignore[call-overload]


def check_mesh(value: object) -> Mesh:
    """A :class:`~zpm.lgl.Mesh` (from :func:`zpm.lgl.mesh`) whose total order ``Σ N_s``
    is at most the largest order (:data:`zpm.scenario.NODES_RANGE`), as a scenario's
    ``solver.segments``.
    """
    from zpm.lgl import Mesh

    if not isinstance(value, Mesh):
        raise ValidationError(
            f"mesh: expected a Mesh (from zpm.lgl.mesh), got {type(value).__name__} "
            f"{_shown(value, 40)}"
        )
    hi = NODES_RANGE[1]
    if value.order > hi:
        raise ValidationError(
            f"mesh: total order {value.order} (orders {list(value.orders)}) exceeds {hi}; "
            "use fewer or lower-order segments"
        )
    return value


def check_count(value: object, name: str) -> int:
    """A positive integer (``True`` is not one)."""
    if not _is_int(value) or int(value) < 1:  # type: ignore[call-overload]
        raise ValidationError(f"{name}: must be a positive integer, got {_shown(value)}")
    return int(value)  # type: ignore[call-overload]


def check_seconds(value: object, name: str) -> float:
    """A finite positive number of seconds."""
    number = _number(value)
    if number is None or number <= 0.0:
        raise ValidationError(
            f"{name}: must be a finite positive number of seconds, got {_shown(value)}"
        )
    return number


def check_seed(value: object) -> int:
    """A random seed: an integer >= 0."""
    if not _is_int(value) or int(value) < 0:  # type: ignore[call-overload]
        raise ValidationError(f"seed: must be a non-negative integer, got {_shown(value)}")
    return int(value)  # type: ignore[call-overload]


# ---------------------------------------------------------------------------
# guidance


def check_modes(value: object) -> tuple[str, ...]:
    """The guidance modes of a study: distinct names of :data:`zpm.modes.GUIDANCE`,
    ``open`` first (every mode is judged against open loop).
    """
    modes: tuple[object, ...] = ()
    if isinstance(value, Sequence) and not isinstance(value, str | bytes):
        modes = tuple(value)
    known = all(isinstance(m, str) and m in GUIDANCE for m in modes)
    if not (known and modes and modes[0] == OPEN and len(set(modes)) == len(modes)):
        raise ValidationError(
            f"modes: expected distinct modes from {', '.join(GUIDANCE)}, open first; "
            f"got {_shown(value, 90)}"
        )
    return modes  # type: ignore[return-value]


def check_weights_apply(guidance: str, q: object, r: object) -> None:
    """MPC weights ``q`` and ``r`` are given only with an MPC mode (no other law has them)."""
    mpc = [g for g, law in LINEAR_LAWS.items() if law == "mpc"]
    if (q is not None or r is not None) and guidance not in mpc:
        raise ValidationError(
            f"q, r: MPC weights apply only to guidance {' or '.join(mpc)}, got guidance "
            f"{guidance!r}"
        )


def check_solver(solver: object, guidance: str) -> None:
    """A TPBVP solver other than the default is named only with a linear law (the only
    modes that solve a TPBVP).
    """
    if solver != DEFAULT_SOLVER and guidance not in LINEAR_LAWS:
        raise ValidationError(
            f"solver: {_shown(solver)} applies only to the linear laws "
            f"({', '.join(LINEAR_LAWS)}), got guidance {guidance!r}"
        )


# ---------------------------------------------------------------------------
# intervals and perturbations


def check_command_interval(value: object, duration: float) -> float:
    """The hold interval of the commands (s) for a maneuver of ``duration`` s, checked.

    It must be in ``(0, duration]`` and give at most :data:`MAX_COMMANDS` commands.
    """
    number = _number(value)
    if number is None or not 0.0 < number <= duration:
        raise ValidationError(f"command_interval: must be in (0, {duration:g}] s, got {value!r}")
    return _at_most(number, duration, MAX_COMMANDS, "command_interval", "commands")


def check_step(value: object, duration: float) -> float:
    """The longest RK4 step of a batched flight (s), checked: > 0, at most MAX_STEPS steps."""
    number = _number(value)
    if number is None or number <= 0.0:
        raise ValidationError(f"step: must be a positive finite RK4 step in s, got {value!r}")
    return _at_most(number, duration, MAX_STEPS, "step", "RK4 steps")


def _at_most(number: float, duration: float, most: int, name: str, what: str) -> float:
    """``number`` s, unless it cuts the ``duration``-s maneuver into more than ``most``."""
    count = math.ceil(duration / number - 1e-9)
    if count > most:
        raise ValidationError(
            f"{name}: {number:g} s gives {count:,} {what} over the {duration:g}-s maneuver, "
            f"more than {most:,}; use at least {duration / most:.3g} s"
        )
    return number


def check_update_interval_value(value: object) -> float | None:
    """Seconds between guidance updates on their own: a positive number, or ``None`` (one
    update at t0); :func:`check_update_interval` checks them against a flight's grid.
    """
    if value is None:
        return None
    number = _number(value)
    if number is None or number <= 0.0:
        raise ValidationError(
            f"update_interval: must be a positive number of seconds or t0 only, got {value!r}"
        )
    return number


def check_update_interval(value: object, command_interval: float, duration: float) -> float | None:
    """Seconds between guidance updates (``None``: one update at t0), checked.

    A positive multiple of ``command_interval`` (updates replace commands at
    command times), giving at most :data:`MAX_UPDATES` updates over ``duration``.
    """
    number = check_update_interval_value(value)
    if number is None:
        return None
    ratio = number / command_interval
    if round(ratio) < 1 or abs(ratio - round(ratio)) > MULTIPLE_RTOL * max(ratio, 1.0):
        raise ValidationError(
            f"update_interval: must be a multiple of the command interval "
            f"({command_interval:g} s), got {number:g} s"
        )
    count = math.ceil(duration / number - 1e-9)
    if count > MAX_UPDATES:
        raise ValidationError(
            f"update_interval: {number:g} s gives {count:,} updates over the {duration:g}-s "
            f"maneuver, more than {MAX_UPDATES:,}; use at least "
            f"{duration / MAX_UPDATES:.3g} s"
        )
    return number


def _norm(values: Sequence[float] | FloatArray) -> float:
    """Euclidean norm without overflow (hypot scales; 1e300 gives 1e300, not inf)."""
    return float(math.hypot(*(float(v) for v in values)))


def check_perturbation(
    attitude_deg: Sequence[float],
    rate_mdeg_s: Sequence[float],
    momentum: Sequence[float],
    h_sat: float,
    inertia: ArrayLike,
) -> None:
    """Initial-state perturbations within a flyable scale (see :data:`PERTURBATION_SCALE`).

    ``attitude_deg`` each within ±360 deg; the rate (mdeg/s) and momentum norms
    within :data:`PERTURBATION_SCALE` times ``h_sat / J_min`` and ``h_sat``.
    """
    att = np.asarray(attitude_deg, dtype=float)
    if not np.all(np.isfinite(att)) or np.max(np.abs(att), initial=0.0) > 360.0:
        raise ValidationError(
            f"perturbation.attitude_deg: each angle must be within ±360 deg, got "
            f"{tuple(att.tolist())}"
        )
    rate_max = math.degrees(rate_limit(h_sat, inertia)) * 1e3
    rate = _norm(rate_mdeg_s)
    if not rate <= rate_max:
        raise ValidationError(
            f"perturbation.rate_mdeg_s: norm {rate:.3g} mdeg/s exceeds {rate_max:.3g} "
            f"mdeg/s ({PERTURBATION_SCALE:g} times the rate the CMGs can absorb, h_sat / J_min)"
        )
    mom = _norm(momentum)
    if not mom <= momentum_limit(h_sat):
        raise ValidationError(
            f"perturbation.momentum: norm {mom:.3g} exceeds {PERTURBATION_SCALE:g} h_sat "
            f"= {momentum_limit(h_sat):.3g}"
        )


def check_ranges_for(ranges: dict[str, float], scenario: Scenario) -> None:
    """Campaign half-widths within the scale :func:`check_perturbation` allows one flight.

    ``ranges`` are a factor's checked half-widths (positive, finite: see
    :func:`zpm.campaign.perturbations.validate_ranges`).  A draw may reach ``±range``
    on each axis, so the per-axis half-widths are bounded by the single-flight limits
    over ``√3``: the attitude by 360 deg, the rate and momentum by :func:`rate_limit`
    and :func:`momentum_limit`, and the bias torque by one that would sweep
    :data:`PERTURBATION_SCALE` times ``h_sat`` over the maneuver.  Raises
    :class:`ValidationError` naming the range and its largest accepted value.
    """
    root3 = math.sqrt(3.0)
    top = {
        "attitude_deg": 360.0,
        "rate_mdeg_s": math.degrees(rate_limit(scenario.h_sat, scenario.inertia)) * 1e3 / root3,
        "momentum": momentum_limit(scenario.h_sat) / root3,
        "bias_torque": PERTURBATION_SCALE * float(scenario.h_sat) / scenario.duration / root3,
    }
    for key, value in ranges.items():
        limit = top.get(key)
        if limit is not None and not value <= limit:
            raise ValidationError(
                f"range: {key} = {value:g} is out of scale for {scenario.name}; "
                f"give a half-width <= {limit:.4g}"
            )
