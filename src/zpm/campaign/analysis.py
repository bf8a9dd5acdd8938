"""Campaign statistics: failure fraction, tolerance limits, uncertainty windows (docs/method.md §8).

Definitions (documented choices where the method leaves one):

* a sample **fails** when its CMG momentum reached ``h_sat`` (docs/method.md §2);
* the **tolerance limit** of a single-factor campaign is the largest
  perturbation magnitude below which no sample failed: the smallest
  magnitude among the failures.  With no failure it is only known to exceed
  the largest magnitude sampled, reported with ``bounded = False``;
* the **uncertainty window** of a coupled campaign is the box
  ``[0, a] × [0, r]`` (attitude-error magnitude in deg × rate-error
  magnitude in mdeg/s) of largest *area* ``a·r`` with no failure inside it;
  its far sides may pass through a failure (the window is the supremum).  The area criterion is
  invariant to the units of either axis.  The box is capped by the largest
  magnitudes sampled; ``touches_range`` says when a side is set by that cap
  instead of by a failure, i.e. the window may be wider than reported.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from zpm.correction.uncertainty import POSTERIOR_COLUMNS


def tolerance_limit(magnitude: ArrayLike, failed: ArrayLike) -> dict[str, Any]:
    """The tolerance limit of ``magnitude`` (module docstring): ``value`` and ``bounded``."""
    mag = np.asarray(magnitude, dtype=float)
    bad = np.asarray(failed, dtype=bool)
    if mag.size == 0:
        return {"value": None, "bounded": False}
    if bad.any():
        return {"value": float(mag[bad].min()), "bounded": True}
    return {"value": float(mag.max()), "bounded": False}


def uncertainty_window(
    attitude_deg: ArrayLike, rate_mdeg_s: ArrayLike, failed: ArrayLike
) -> dict[str, Any]:
    """Largest-area failure-free box ``[0, a] × [0, r]`` (see module docstring)."""
    a = np.asarray(attitude_deg, dtype=float)
    r = np.asarray(rate_mdeg_s, dtype=float)
    bad = np.asarray(failed, dtype=bool)
    a_cap, r_cap = float(a.max(initial=0.0)), float(r.max(initial=0.0))
    fa, fr = a[bad], r[bad]
    # For an attitude side A the rate side can grow until the first failure with
    # a_i < A: R(A) = min(r_cap, min{r_i : a_i < A}), a non-increasing step
    # function of A that drops just after each failure, so the best A is a
    # failure's attitude magnitude or the cap.
    best = (0.0, 0.0, -1.0)
    for side in np.unique(np.concatenate([fa[fa <= a_cap], [a_cap]])):
        r_side = float(min(r_cap, fr[fa < side].min(initial=np.inf)))
        if side * r_side > best[2]:
            best = (float(side), r_side, float(side * r_side))
    att_side, rate_side, area = best
    touches = bool(att_side >= a_cap or rate_side >= r_cap)
    return {
        "attitude_deg": att_side,
        "rate_mdeg_s": rate_side,
        "area": max(area, 0.0),
        "touches_range": touches,
        "sampled_attitude_max_deg": a_cap,
        "sampled_rate_max_mdeg_s": r_cap,
    }


def summarize(
    factor: str, columns: dict[str, np.ndarray], magnitude: tuple[str, ...]
) -> dict[str, Any]:
    """Statistics of one ``factor``'s result ``columns`` (docs/method.md §8; module docstring)."""
    failed = np.asarray(columns["saturated"], dtype=bool)
    n = int(failed.size)
    out: dict[str, Any] = {
        "samples": n,
        "failures": int(failed.sum()),
        "failure_fraction": float(failed.mean()) if n else 0.0,
        "peak_momentum_pct_max": float(np.max(columns["peak_momentum_pct"])) if n else None,
    }
    if n and "peak_momentum" in columns:
        out["peak_momentum_median"] = float(np.median(columns["peak_momentum"]))
    # guidance diagnostics: what the plans expected against what was flown, refused plans
    planned = np.asarray(columns.get("planned_peak_momentum", np.full(n, np.nan)), dtype=float)
    if n and np.isfinite(planned).any():
        out["planned_peak_momentum_median"] = float(np.nanmedian(planned))
        out["planned_peak_momentum_max"] = float(np.nanmax(planned))
    refused = np.asarray(columns.get("updates_refused", np.full(n, np.nan)), dtype=float)
    if n and np.isfinite(refused).any():
        out["updates_refused"] = int(np.nansum(refused))
    fallback = np.asarray(columns.get("updates_fallback", np.full(n, np.nan)), dtype=float)
    if n and np.isfinite(fallback).any():
        out["updates_fallback"] = int(np.nansum(fallback))
        out["samples_with_fallback"] = int(np.sum(fallback > 0))
    for col in ("estimate_inertia_error", "estimate_bias_error", *POSTERIOR_COLUMNS):
        vals = np.asarray(columns.get(col, np.full(n, np.nan)), dtype=float)
        if n and np.isfinite(vals).any():
            # the 2σ share is pooled over the samples (the consistency check), else medians
            if col == "estimate_within_2sigma":
                out[f"{col}_mean"] = float(np.nanmean(vals))
            else:
                out[f"{col}_median"] = float(np.nanmedian(vals))
    limits = {}
    for col in magnitude:
        limits[col] = tolerance_limit(columns[col], failed)
    out["tolerance_limit"] = limits
    if factor == "window":
        out["window"] = uncertainty_window(columns["attitude_deg"], columns["rate_mdeg_s"], failed)
    return out
