"""The library refuses what the command line refuses, at the entry of each public call.

Every case here once hung (a gain of -1 or a body rate of 1e300 integrated for more
than 90 s), tried to allocate 43.7 TiB (a command interval of 1e-9 s), ran for
minutes (order 201: 535 s; a study refused after 59 s of campaigns) or raised a raw
``ValueError``/``AttributeError``.  Each must now raise an exported error class
(a :class:`zpm.ZpmError`) with a one-line message naming the argument, within a
second, and a refused study must leave no output directory behind.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import zpm
from zpm import validation
from zpm.lgl import mesh
from zpm.nominal import Solution
from zpm.options import ExecutorOptions, GuidanceOptions, StudySettings
from zpm.scenario import Scenario
from zpm.study import run_study

#: Generous: every check is arithmetic on a few numbers (measured well under 10 ms).
LIMIT_S = 1.0

Call = Callable[[Scenario, Solution, Solution, Path], Any]


def _state(s: Scenario, index: slice | int, value: float) -> np.ndarray:
    x = s.initial.vector()
    x[index] = value
    return x


#: In a study case: fly the formulation-Z nominal.
NOMINAL_Z = object()


def _study(**kwargs: Any) -> Call:
    """A study call; its options objects are built in the call (they check themselves)."""

    def call(s: Scenario, z: Solution, sl: Solution, tmp: Path) -> Any:
        args: dict[str, Any] = {"samples": 2, "modes": ("open",), "workers": 1, "nominal": sl}
        args.update(kwargs)
        if args["nominal"] is NOMINAL_Z:
            args["nominal"] = z
        fields = ("samples", "window_samples", "seed", "modes", "reopt_samples")
        study = StudySettings(**{k: args.pop(k) for k in fields if k in args})
        guidance = GuidanceOptions(**{k: args.pop(k) for k in ("update_interval",) if k in args})
        run = ExecutorOptions(
            **{k: args.pop(k) for k in ("executor", "workers") if k in args}, progress=False
        )
        return run_study(args.pop("scenario", s), tmp / "study", study, guidance, run, **args)

    return call


def _context_range(factor: str, key: str) -> Call:
    def call(s: Scenario, z: Solution, sl: Solution, tmp: Path) -> Any:
        return zpm.build_context(s, z, factor, 0, ranges={key: 1e300})

    return call


V, C, K = zpm.ValidationError, zpm.CorrectionError, zpm.CampaignError

#: (id, call, exported class, what the message must name)
CASES: list[tuple[str, Call, type[Exception], str]] = [
    # zpm.fly: gains
    ("fly-kp-negative", lambda s, z, sl, t: zpm.fly(s, z, kp=-1), V, "kp:"),
    ("fly-kp-nan", lambda s, z, sl, t: zpm.fly(s, z, kp=math.nan), V, "kp:"),
    ("fly-kp-huge", lambda s, z, sl, t: zpm.fly(s, z, kp=1e300), V, "kp:"),
    ("fly-kp-inf", lambda s, z, sl, t: zpm.fly(s, z, kp=math.inf), V, "kp:"),
    ("fly-kp-zero", lambda s, z, sl, t: zpm.fly(s, z, kp=0.0), V, "kp:"),
    ("fly-kp-bool", lambda s, z, sl, t: zpm.fly(s, z, kp=True), V, "kp:"),
    ("fly-kp-text", lambda s, z, sl, t: zpm.fly(s, z, kp="1e-4"), V, "kp:"),
    ("fly-kd-negative", lambda s, z, sl, t: zpm.fly(s, z, kd=-1), V, "kd:"),
    ("fly-kd-nan", lambda s, z, sl, t: zpm.fly(s, z, kd=math.nan), V, "kd:"),
    ("fly-kd-huge", lambda s, z, sl, t: zpm.fly(s, z, kd=1e300), V, "kd:"),
    ("fly-kd-zero", lambda s, z, sl, t: zpm.fly(s, z, kd=0.0), V, "kd:"),
    # zpm.fly: the initial state
    ("fly-x0-rate", lambda s, z, sl, t: zpm.fly(s, z, x0=_state(s, 0, 1e300)), V, "x0:"),
    ("fly-x0-rate-10", lambda s, z, sl, t: zpm.fly(s, z, x0=_state(s, 1, 10.0)), V, "x0:"),
    ("fly-x0-momentum", lambda s, z, sl, t: zpm.fly(s, z, x0=_state(s, 3, 1e300)), V, "x0:"),
    ("fly-x0-momentum-1e8", lambda s, z, sl, t: zpm.fly(s, z, x0=_state(s, 4, 1e8)), V, "x0:"),
    ("fly-x0-nan", lambda s, z, sl, t: zpm.fly(s, z, x0=_state(s, 2, math.nan)), V, "x0:"),
    (
        "fly-x0-zero-quaternion",
        lambda s, z, sl, t: zpm.fly(s, z, x0=_state(s, slice(6, 10), 0.0)),
        V,
        "x0:",
    ),
    (
        "fly-x0-quaternion-norm-2",
        lambda s, z, sl, t: zpm.fly(s, z, x0=_state(s, slice(6, 10), 1.0)),
        V,
        "x0:",
    ),
    ("fly-x0-short", lambda s, z, sl, t: zpm.fly(s, z, x0=s.initial.vector()[:9]), V, "x0:"),
    ("fly-x0-text", lambda s, z, sl, t: zpm.fly(s, z, x0=["0"] * 10), V, "x0:"),
    ("fly-x0-bools", lambda s, z, sl, t: zpm.fly(s, z, x0=[True] * 10), V, "x0:"),
    # zpm.fly: the command interval, the scenario, the nominal, the plant
    (
        "fly-command-interval-tiny",
        lambda s, z, sl, t: zpm.fly(s, z, command_interval=1e-9),
        V,
        "command_interval:",
    ),
    (
        "fly-command-interval-negative",
        lambda s, z, sl, t: zpm.fly(s, z, command_interval=-1.0),
        V,
        "command_interval:",
    ),
    (
        "fly-command-interval-nan",
        lambda s, z, sl, t: zpm.fly(s, z, command_interval=math.nan),
        V,
        "command_interval:",
    ),
    (
        "fly-command-interval-bool",
        lambda s, z, sl, t: zpm.fly(s, z, command_interval=True),
        V,
        "command_interval:",
    ),
    (
        "fly-command-interval-beyond-tf",
        lambda s, z, sl, t: zpm.fly(s, z, command_interval=1e9),
        V,
        "command_interval:",
    ),
    ("fly-scenario-none", lambda s, z, sl, t: zpm.fly(None, z), V, "scenario:"),
    ("fly-scenario-name", lambda s, z, sl, t: zpm.fly(s.name, z), V, "scenario:"),
    ("fly-solution-none", lambda s, z, sl, t: zpm.fly(s, None), V, "solution:"),
    ("fly-plant-text", lambda s, z, sl, t: zpm.fly(s, z, plant="iss"), V, "plant:"),
    # zpm.fly_guided: intervals, state, mode, weights, solver, nominal
    (
        "guided-update-interval-tiny",
        lambda s, z, sl, t: zpm.fly_guided(s, sl, "noc", update_interval=1e-9),
        V,
        "update_interval:",
    ),
    (
        "guided-update-interval-not-a-multiple",
        lambda s, z, sl, t: zpm.fly_guided(s, sl, "noc", update_interval=7.0),
        V,
        "update_interval:",
    ),
    (
        "guided-update-interval-negative",
        lambda s, z, sl, t: zpm.fly_guided(s, sl, "noc", update_interval=-1.0),
        V,
        "update_interval:",
    ),
    (
        "guided-update-interval-nan",
        lambda s, z, sl, t: zpm.fly_guided(s, sl, "bounded", update_interval=math.nan),
        V,
        "update_interval:",
    ),
    (
        "guided-update-interval-bool",
        lambda s, z, sl, t: zpm.fly_guided(s, sl, "mpc", update_interval=True),
        V,
        "update_interval:",
    ),
    (
        "guided-command-interval-tiny",
        lambda s, z, sl, t: zpm.fly_guided(s, sl, "noc", command_interval=1e-9),
        V,
        "command_interval:",
    ),
    (
        "guided-x0-rate",
        lambda s, z, sl, t: zpm.fly_guided(s, sl, "noc", x0=_state(s, 0, 1e300)),
        V,
        "x0:",
    ),
    (
        "guided-x0-momentum",
        lambda s, z, sl, t: zpm.fly_guided(s, sl, "reopt", x0=_state(s, 5, -1e300)),
        V,
        "x0:",
    ),
    ("guided-mode-unknown", lambda s, z, sl, t: zpm.fly_guided(s, sl, "lqr"), C, "guidance:"),
    ("guided-mode-none", lambda s, z, sl, t: zpm.fly_guided(s, sl, None), C, "guidance:"),
    ("guided-nominal-z", lambda s, z, sl, t: zpm.fly_guided(s, z, "noc"), C, "nominal:"),
    ("guided-nominal-none", lambda s, z, sl, t: zpm.fly_guided(s, None, "noc"), V, "nominal:"),
    ("guided-scenario-none", lambda s, z, sl, t: zpm.fly_guided(None, sl), V, "scenario:"),
    (
        "guided-weights-without-mpc",
        lambda s, z, sl, t: zpm.fly_guided(s, sl, "noc", q=np.eye(10)),
        V,
        "q, r:",
    ),
    (
        "guided-weights-not-finite",
        lambda s, z, sl, t: zpm.fly_guided(s, sl, "mpc", r=np.full(4, math.nan)),
        C,
        "mpc R",
    ),
    (
        "guided-solver-unknown",
        lambda s, z, sl, t: zpm.fly_guided(s, sl, "noc", solver="exact"),
        C,
        "solver",
    ),
    (
        "guided-solver-without-linear-law",
        lambda s, z, sl, t: zpm.fly_guided(s, sl, "bounded", solver="reference"),
        V,
        "solver:",
    ),
    # zpm.solve
    ("solve-order-201", lambda s, z, sl, t: zpm.solve(s, order=201), V, "order:"),
    ("solve-order-3", lambda s, z, sl, t: zpm.solve(s, order=3), V, "order:"),
    ("solve-order-nan", lambda s, z, sl, t: zpm.solve(s, order=math.nan), V, "order:"),
    ("solve-order-float", lambda s, z, sl, t: zpm.solve(s, order=24.0), V, "order:"),
    ("solve-order-bool", lambda s, z, sl, t: zpm.solve(s, order=True), V, "order:"),
    ("solve-order-text", lambda s, z, sl, t: zpm.solve(s, order="24"), V, "order:"),
    ("solve-scenario-none", lambda s, z, sl, t: zpm.solve(None), V, "scenario:"),
    ("solve-formulation-case", lambda s, z, sl, t: zpm.solve(s, "SLACK"), V, "formulation:"),
    ("solve-formulation-none", lambda s, z, sl, t: zpm.solve(s, None), V, "formulation:"),
    ("solve-formulation-list", lambda s, z, sl, t: zpm.solve(s, ["slack"]), V, "formulation:"),
    (
        "solve-order-and-mesh",
        lambda s, z, sl, t: zpm.solve(s, order=10, mesh=mesh([10, 10])),
        V,
        "order, mesh:",
    ),
    ("solve-mesh-text", lambda s, z, sl, t: zpm.solve(s, mesh="24"), V, "mesh:"),
    ("solve-mesh-too-fine", lambda s, z, sl, t: zpm.solve(s, mesh=mesh([150, 100])), V, "mesh:"),
    ("solve-max-iter-zero", lambda s, z, sl, t: zpm.solve(s, max_iter=0), V, "max_iter:"),
    ("solve-max-iter-bool", lambda s, z, sl, t: zpm.solve(s, max_iter=True), V, "max_iter:"),
    ("solve-max-iter-float", lambda s, z, sl, t: zpm.solve(s, max_iter=2.5), V, "max_iter:"),
    (
        "solve-time-budget-zero",
        lambda s, z, sl, t: zpm.solve(s, time_budget_s=0.0),
        V,
        "time_budget_s:",
    ),
    (
        "solve-time-budget-nan",
        lambda s, z, sl, t: zpm.solve(s, time_budget_s=math.nan),
        V,
        "time_budget_s:",
    ),
    (
        "solve-time-budget-text",
        lambda s, z, sl, t: zpm.solve(s, time_budget_s="1"),
        V,
        "time_budget_s:",
    ),
    (
        "solve-peak-weight-slack",
        lambda s, z, sl, t: zpm.solve(dataclasses.replace(s, peak_weight=1e-2), "slack"),
        V,
        "formulation:",
    ),
    # zpm.run_study: all before the nominal solve and before out_dir is created
    ("study-samples-zero", _study(samples=0), V, "samples:"),
    ("study-samples-bool", _study(samples=True), V, "samples:"),
    ("study-samples-float", _study(samples=2.5), V, "samples:"),
    ("study-window-samples-negative", _study(window_samples=-1), V, "window_samples:"),
    ("study-window-samples-zero", _study(window_samples=0), V, "window_samples:"),
    ("study-reopt-samples-zero", _study(reopt_samples=0), V, "reopt_samples:"),
    ("study-reopt-samples-bool", _study(reopt_samples=False), V, "reopt_samples:"),
    ("study-seed-negative", _study(seed=-1), V, "seed:"),
    ("study-seed-float", _study(seed=1.5), V, "seed:"),
    ("study-seed-bool", _study(seed=True), V, "seed:"),
    ("study-modes-empty", _study(modes=()), V, "modes:"),
    ("study-modes-open-not-first", _study(modes=("noc", "open")), V, "modes:"),
    ("study-modes-twice", _study(modes=("open", "noc", "noc")), V, "modes:"),
    ("study-modes-unknown", _study(modes=("open", "lqr")), V, "modes:"),
    ("study-modes-text", _study(modes="open"), V, "modes:"),
    ("study-modes-none-entry", _study(modes=("open", None)), V, "modes:"),
    ("study-update-interval-7", _study(update_interval=7.0), K, "update_interval:"),
    ("study-update-interval-tiny", _study(update_interval=1e-9), K, "update_interval:"),
    ("study-update-interval-negative", _study(update_interval=-1.0), V, "update_interval:"),
    ("study-executor-unknown", _study(executor="threads"), V, "executor:"),
    ("study-workers-zero", _study(workers=0), V, "workers:"),
    ("study-workers-bool", _study(workers=True), V, "workers:"),
    ("study-nominal-z-guided", _study(modes=("open", "noc"), nominal=NOMINAL_Z), K, "nominal:"),
    ("study-nominal-text", _study(nominal="nominal.json"), K, "nominal:"),
    ("study-scenario-none", _study(scenario=None), K, "scenario:"),
    # zpm.build_context
    (
        "context-scenario-none",
        lambda s, z, sl, t: zpm.build_context(None, z, "attitude", 0),
        K,
        "scenario:",
    ),
    (
        "context-nominal-none",
        lambda s, z, sl, t: zpm.build_context(s, None, "attitude", 0),
        K,
        "nominal:",
    ),
    (
        "context-seed-bool",
        lambda s, z, sl, t: zpm.build_context(s, z, "attitude", True),
        K,
        "seed:",
    ),
    (
        "context-ranges-list",
        lambda s, z, sl, t: zpm.build_context(s, z, "attitude", 0, ranges=[4.0]),
        K,
        "ranges:",
    ),
    # campaign ranges beyond what one flight may start with (each once accepted)
    *[
        (
            f"context-range-{factor}-{key}",
            _context_range(factor, key),
            K,
            f"range: {key}",
        )
        for factor, key in (
            ("attitude", "attitude_deg"),
            ("rate", "rate_mdeg_s"),
            ("window", "rate_mdeg_s"),
            ("momentum", "momentum"),
            ("bias", "bias_torque"),
        )
    ],
    (
        "context-update-interval-7",
        lambda s, z, sl, t: zpm.build_context(
            s, sl, "attitude", 0, guidance=GuidanceOptions("noc", update_interval=7.0)
        ),
        K,
        "update_interval:",
    ),
    (
        "context-command-interval-tiny",
        lambda s, z, sl, t: zpm.build_context(s, z, "attitude", 0, command_interval=1e-9),
        K,
        "command_interval:",
    ),
]


@pytest.mark.parametrize(
    ("call", "cls", "named"), [c[1:] for c in CASES], ids=[c[0] for c in CASES]
)
def test_a_bad_argument_is_refused_at_once_naming_it(
    iss12: Scenario,
    nominal12_z: Solution,
    nominal12_s: Solution,
    tmp_path: Path,
    call: Call,
    cls: type[Exception],
    named: str,
) -> None:
    started = time.perf_counter()
    with pytest.raises(zpm.ZpmError) as err:
        call(iss12, nominal12_z, nominal12_s, tmp_path)
    elapsed = time.perf_counter() - started
    message = str(err.value)
    assert isinstance(err.value, cls), type(err.value)
    assert named in message, message
    assert "\n" not in message and message.strip() == message
    assert elapsed < LIMIT_S, f"{elapsed:.2f} s"
    assert not (tmp_path / "study").exists()  # a refused study leaves nothing behind


def test_every_case_names_an_exported_error_class() -> None:
    exported = {getattr(zpm, name) for name in zpm.__all__ if name.endswith("Error")}
    assert {cls for _, _, cls, _ in CASES} <= exported


def test_a_study_into_a_file_is_refused_before_anything_is_written(
    iss12: Scenario, nominal12_s: Solution, tmp_path: Path
) -> None:
    target = tmp_path / "study"
    target.write_text("not a directory")
    with pytest.raises(zpm.CampaignError, match=r"^out_dir: .* is not a directory$"):
        run_study(iss12, target, StudySettings(2, modes=("open",)), nominal=nominal12_s)
    assert target.read_text() == "not a directory" and sorted(tmp_path.iterdir()) == [target]


# ---------------------------------------------------------------------------
# the checks themselves: what they accept, and that they return what is flown


def test_gains_default_to_the_scenarios_and_pass_good_values_unchanged(iss12: Scenario) -> None:
    assert validation.check_gains(iss12) == (iss12.kp, iss12.kd)
    assert validation.check_gains(iss12, kp=2 * iss12.kp) == (2 * iss12.kp, iss12.kd)
    assert validation.check_gains(iss12, kd=np.float64(0.02)) == (iss12.kp, 0.02)


def test_gain_scale_limit_is_the_scenarios(iss12: Scenario) -> None:
    from zpm.scenario.model import MAX_RATE_PRODUCT

    # the largest kd a scenario file accepts is accepted here, the next float refused
    kd_max = MAX_RATE_PRODUCT / iss12.duration
    assert validation.check_gains(iss12, kd=kd_max)[1] == kd_max
    with pytest.raises(validation.ValidationError, match="^kd: .* out of scale"):
        validation.check_gains(iss12, kd=kd_max * (1 + 1e-12))
    with pytest.raises(zpm.ScenarioError, match="controller.kd: .* out of scale"):
        dataclasses.replace(iss12, kd=kd_max * (1 + 1e-12))


def test_state_limits_are_the_perturbation_limits(iss12: Scenario) -> None:
    x = iss12.initial.vector()
    checked = validation.check_state(x, iss12)
    assert np.array_equal(checked, x) and checked is not x
    w_max = validation.rate_limit(iss12.h_sat, iss12.inertia)
    j_min = float(np.linalg.eigvalsh(np.asarray(iss12.inertia)).min())
    assert w_max == pytest.approx(validation.PERTURBATION_SCALE * iss12.h_sat / j_min)
    # the perturbation check's limit, in mdeg/s, is the same number
    mdeg = math.degrees(w_max) * 1e3
    validation.check_perturbation(
        (0, 0, 0), (mdeg * 0.999, 0, 0), (0, 0, 0), iss12.h_sat, iss12.inertia
    )
    with pytest.raises(validation.ValidationError, match="rate_mdeg_s"):
        validation.check_perturbation(
            (0, 0, 0), (mdeg * 1.001, 0, 0), (0, 0, 0), iss12.h_sat, iss12.inertia
        )
    validation.check_state(_state(iss12, slice(0, 3), w_max * 0.999 / math.sqrt(3)), iss12)
    with pytest.raises(validation.ValidationError, match="^x0: body rate"):
        validation.check_state(_state(iss12, 0, w_max * 1.001), iss12)
    h_max = validation.momentum_limit(iss12.h_sat)
    validation.check_state(_state(iss12, 3, h_max * 0.999), iss12)
    with pytest.raises(validation.ValidationError, match="^x0: CMG momentum"):
        validation.check_state(_state(iss12, 3, h_max * 1.001), iss12)
    # a quaternion within the scenario format's tolerance of unit norm is accepted
    validation.check_state(_state(iss12, 6, x[6] * 1.005), iss12)


def test_order_bounds_are_the_command_lines(iss12: Scenario) -> None:
    from zpm.scenario import NODES_RANGE

    lo, hi = NODES_RANGE
    assert validation.check_order(lo) == lo and validation.check_order(np.int64(hi)) == hi
    for bad in (lo - 1, hi + 1):
        with pytest.raises(validation.ValidationError, match=rf"^order: .* \[{lo}, {hi}\]"):
            validation.check_order(bad)


def test_modes_open_first_distinct_known() -> None:
    assert validation.check_modes(["open", "noc"]) == ("open", "noc")
    assert validation.check_modes(("open",)) == ("open",)
    for bad in ((), ("noc",), ("open", "open"), ("open", "x"), "open", None, ("open", ["noc"])):
        with pytest.raises(validation.ValidationError, match="^modes: "):
            validation.check_modes(bad)


def test_formulation_aliases_are_accepted() -> None:
    from zpm.nominal.problem import check_formulation

    assert check_formulation("zpm") == "inequality"
    assert check_formulation("slack") == "slack"
    with pytest.raises(validation.ValidationError, match="^formulation: must be one of"):
        check_formulation("z")
