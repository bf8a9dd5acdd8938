"""The plant: the commanded maneuver flown in the nonlinear dynamics (docs/method.md §2–3, §8).

:mod:`zpm.plant.loop` holds the closed loop's equations, written once;
:mod:`zpm.plant.single` flies one maneuver with an adaptive integrator (the
reference flight, :func:`zpm.fly`); :mod:`zpm.plant.batch` flies many at once
with fixed-step RK4 (campaigns, the oracle); :mod:`zpm.plant.perturbation`
perturbs a flight's initial state.
"""
