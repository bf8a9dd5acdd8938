"""Scenario errors and the value checks shared by the TOML reader and the dataclasses.

Every check raises :class:`ScenarioError` with a one-line message naming the
source, the dotted TOML field, the problem and the fix (docs/scenario-format.md,
"Validation").
"""

from __future__ import annotations

import math
import unicodedata
from typing import Any

import numpy as np

from zpm.errors import ZpmError
from zpm.types import FloatArray

NODES_RANGE = (4, 200)
QUATERNION_NORM_TOL = 0.01
INERTIA_SYMMETRY_RTOL = 1e-9
#: Most commands a flight may hold (a 6000-s maneuver: intervals down to 6 ms).
MAX_COMMANDS = 1_000_000
_TRIANGLE_RTOL = 1e-12
#: Largest ``torque_max·(tf − t0)/h_sat`` (rad): above it the limit limits nothing and overflows.
#: Measured: docs/experiments/2026-12-22-tuned-constants.md#max_torque_sweep.
MAX_TORQUE_SWEEP = 1e7
_UNIT_NORM_SLACK = 4.0 * float(np.finfo(float).eps)


# ---------------------------------------------------------------------------
# errors


class ScenarioError(ZpmError, ValueError):
    """Invalid or unreadable scenario.

    ``str(err)`` is a single line naming the source, the dotted TOML field
    (e.g. ``vehicle.inertia``) and the fix.  ``err.field`` is that dotted
    path (``None`` for file-level problems), ``err.source`` the file path,
    ``"builtin:<name>"`` or ``"<string>"``.
    """

    def __init__(
        self, message: str, *, field: str | None = None, source: str | None = None
    ) -> None:
        message = " ".join(str(message).split())
        super().__init__(message)
        self.field = field
        self.source = source


def _fail(field: str | None, problem: str, fix: str, source: str | None) -> ScenarioError:
    where = f"{field}: " if field else ""
    prefix = f"{source}: " if source else ""
    return ScenarioError(f"{prefix}{where}{problem}; fix: {fix}", field=field, source=source)


def _short(value: object, limit: int = 60) -> str:
    text = " ".join(repr(value).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


# ---------------------------------------------------------------------------
# value checks shared by the TOML reader and the dataclasses


def _is_number(value: object) -> bool:
    return isinstance(value, int | float | np.integer | np.floating) and not isinstance(
        value, bool | np.bool_
    )


def _finite_float(value: object, field: str, source: str | None, hint: str) -> float:
    if not _is_number(value):
        raise _fail(field, f"must be a number, got {_short(value)}", hint, source)
    out = float(value)  # type: ignore[arg-type]
    if not math.isfinite(out):
        raise _fail(field, f"must be finite, got {out}", hint, source)
    return out


def _float_array(
    value: object, shape: tuple[int, ...], field: str, source: str | None, hint: str
) -> FloatArray:
    """Finite float array of ``shape`` from a (nested) sequence or array; read-only copy."""
    what = (
        f"a list of {shape[0]} numbers"
        if len(shape) == 1
        else f"a {shape[0]}x{shape[1]} list of lists of numbers"
    )
    if isinstance(value, np.ndarray):
        if value.dtype == np.bool_ or not (
            np.issubdtype(value.dtype, np.floating) or np.issubdtype(value.dtype, np.integer)
        ):
            raise _fail(field, f"must be {what}, got dtype {value.dtype}", hint, source)
        arr = np.array(value, dtype=float)
    else:
        if not isinstance(value, list | tuple):
            raise _fail(field, f"must be {what}, got {_short(value)}", hint, source)
        if len(value) != shape[0]:
            raise _fail(field, f"must be {what}, got {len(value)} entries", hint, source)
        rows: list[Any] = []
        for i, item in enumerate(value):
            if len(shape) == 1:
                if not _is_number(item):
                    raise _fail(
                        field, f"entry {i + 1} must be a number, got {_short(item)}", hint, source
                    )
                rows.append(float(item))
            else:
                if not isinstance(item, list | tuple | np.ndarray) or len(item) != shape[1]:
                    raise _fail(
                        field,
                        f"row {i + 1} must be a list of {shape[1]} numbers, got {_short(item)}",
                        hint,
                        source,
                    )
                for j, x in enumerate(item):
                    if not _is_number(x):
                        raise _fail(
                            field,
                            f"entry ({i + 1},{j + 1}) must be a number, got {_short(x)}",
                            hint,
                            source,
                        )
                rows.append([float(x) for x in item])
        arr = np.array(rows, dtype=float)
    if arr.shape != shape:
        raise _fail(field, f"must be {what}, got shape {arr.shape}", hint, source)
    if not np.all(np.isfinite(arr)):
        raise _fail(field, f"must be finite, got {_short(arr.tolist())}", hint, source)
    arr.setflags(write=False)
    return arr


def _readonly(arr: FloatArray) -> FloatArray:
    out = np.array(arr, dtype=float)
    out.setflags(write=False)
    return out


def _unit_quaternion(value: object, field: str, source: str | None) -> FloatArray:
    hint = "give four finite numbers [q0, q1, q2, q3], scalar first, of unit norm"
    q = _float_array(value, (4,), field, source, hint)
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > QUATERNION_NORM_TOL:
        raise _fail(
            field,
            f"norm {norm:.6g} differs from 1 by more than {QUATERNION_NORM_TOL}",
            "check the components (a unit quaternion, scalar first)",
            source,
        )
    # Leave an already-unit quaternion untouched so that normalisation is idempotent
    # (this makes loads(to_toml(s)) == s exact).
    return q if abs(norm - 1.0) <= _UNIT_NORM_SLACK else _readonly(q / norm)


def _check_text(value: object, field: str, source: str | None, *, name: bool = False) -> str:
    if not isinstance(value, str):
        raise _fail(field, f"must be a string, got {_short(value)}", 'quote it: "..."', source)
    if any(unicodedata.category(c) == "Cc" for c in value):
        raise _fail(
            field,
            "contains control characters (newline, tab, ...)",
            "use a single line of printable text",
            source,
        )
    if name:
        if not value.strip():
            raise _fail(field, "must not be empty", 'give a name such as "my-maneuver"', source)
        if "/" in value or "\\" in value:
            raise _fail(
                field, "must not contain / or \\", 'use a plain name such as "my-maneuver"', source
            )
    return value


def _check_label(value: object, field: str, source: str | None) -> str:
    """A unit label: one line of text, not empty."""
    label = _check_text(value, field, source)
    if not label.strip():
        raise _fail(field, "must not be empty", 'give a label, e.g. "s"', source)
    return label


def inertia_problem(inertia: FloatArray) -> tuple[str, str] | None:
    """Why a finite 3×3 matrix is not a physically realisable inertia, or ``None`` if it is.

    The conditions of ``vehicle.inertia`` (docs/scenario-format.md, "Validation"):
    symmetric (``max|J − Jᵀ| ≤ 1e−9 · max|J|``), positive definite, and the principal
    moments ``I1 ≤ I2 ≤ I3`` satisfy the triangle inequality ``I1 + I2 ≥ I3`` (to a
    relative ``1e−12``; a body's moments are ``∫(y² + z²) dm`` etc., so no moment
    exceeds the sum of the other two).  Returns ``(problem, fix)``, the two halves of
    the one-line message.  The scenario loader and the inertia draws of a campaign
    (:mod:`zpm.campaign.perturbations`) both use this one function.
    """
    j = np.asarray(inertia, dtype=float)
    scale = float(np.max(np.abs(j)))
    asym = float(np.max(np.abs(j - j.T)))
    if asym > INERTIA_SYMMETRY_RTOL * scale:
        return (
            f"not symmetric (max |J - J^T| = {asym:.6g} > {INERTIA_SYMMETRY_RTOL:g} * max |J|)",
            "make entry (i,j) equal to entry (j,i)",
        )
    moments = np.linalg.eigvalsh(0.5 * (j + j.T))
    if not np.all(moments > 0.0):
        return (
            f"not positive definite (principal moments {_short(moments.tolist(), 90)})",
            "check signs and magnitudes: the principal moments of inertia must all be > 0",
        )
    i1, i2, i3 = (float(x) for x in moments)
    if i1 + i2 < i3 * (1.0 - _TRIANGLE_RTOL):
        return (
            f"not physically realisable: principal moments {i1:.6g}, {i2:.6g}, {i3:.6g} "
            "violate the triangle inequality I1 + I2 >= I3",
            "check the diagonal entries (no principal moment may exceed the sum of the others)",
        )
    return None


def _check_inertia(value: object, field: str, source: str | None) -> FloatArray:
    hint = "give a symmetric 3x3 list of lists [[Jxx, Jxy, Jxz], [Jxy, Jyy, Jyz], [Jxz, Jyz, Jzz]]"
    j = _float_array(value, (3, 3), field, source, hint)
    problem = inertia_problem(j)
    if problem is not None:
        raise _fail(field, problem[0], problem[1], source)
    return _readonly(0.5 * (j + j.T))


def _check_integer(value: object, field: str, source: str) -> int:
    lo, hi = NODES_RANGE
    if not isinstance(value, int) or isinstance(value, bool):
        raise _fail(
            field,
            f"must be an integer, got {_short(value)}",
            f"give an integer in [{lo}, {hi}] (no decimal point)",
            source,
        )
    return value


def check_torque_max(
    value: object,
    h_sat: float,
    duration: float,
    momentum_change: float,
    field: str,
    source: str | None,
) -> float:
    """``[maneuver] torque_max``: a finite CMG torque limit that can bind and can be met.

    ``h_sat`` is the CMG capacity, ``duration`` ``tf − t0`` and ``momentum_change``
    ``|h_f − h_0|`` (the scenario's units).  Refused, with a one-line
    :class:`ScenarioError` naming ``field``: a non-number, ``inf``/``nan``, ``≤ 0``;
    a limit with ``τ_max · duration / h_sat > MAX_TORQUE_SWEEP`` (it limits nothing,
    see :data:`MAX_TORQUE_SWEEP`); and a limit below ``|h_f − h_0| / duration``, which
    no design can meet: ``ḣ = u`` (docs/method.md (D2)), so
    ``|h_f − h_0| = |∫u dt| ≤ τ_max · (tf − t0)``.
    """
    hint = "give the CMG torque limit (> 0, torque unit) or drop the key for no limit"
    tau = _finite_float(value, field, source, hint)
    if tau <= 0.0:
        raise _fail(field, f"must be > 0, got {tau:g}", hint, source)
    top = MAX_TORQUE_SWEEP * h_sat / duration
    sweep = tau * duration / h_sat
    if not sweep <= MAX_TORQUE_SWEEP:
        raise _fail(
            field,
            f"{tau:g} is out of scale: torque_max * (tf - t0) / vehicle.h_sat = {sweep:.3g} "
            f"exceeds {MAX_TORQUE_SWEEP:g} (the limit would let the CMGs sweep their whole "
            f"capacity more than {MAX_TORQUE_SWEEP:g} times over the maneuver: it limits nothing)",
            f"drop the key for no limit, or give a CMG torque limit <= {top:.3g}",
            source,
        )
    if not math.isfinite(tau * tau):  # possible only with an absurd h_sat / (tf - t0)
        raise _fail(
            field,
            f"{tau:g} is out of scale: torque_max^2 overflows a float",
            "check the value and its unit, or drop the key for no limit",
            source,
        )
    floor = momentum_change / duration
    if tau < floor:
        raise _fail(
            field,
            f"{tau:g} is below |h_f - h_0| / (tf - t0) = {floor:.6g}: no torque history "
            "within the limit carries the CMG momentum from maneuver.initial to maneuver.final",
            f"give a limit >= {floor:.6g}, or drop the key for no limit",
            source,
        )
    return tau
