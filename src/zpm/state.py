"""The layout of the state vector, named once (docs/method.md §2, §5.2).

The plant and formulation Z (``"zpm"``) have ten states, formulation S
(``"slack"``) one more::

    x = [ω (3), h (3), q (4)]        10 states
    x = [ω (3), h (3), q (4), a]     11 states (formulation S)

* ``x[OMEGA]``: ω, body inertial angular velocity, body axes, rad per time unit;
* ``x[MOMENTUM]``: h, total CMG momentum, body axes, momentum unit;
* ``x[QUATERNION]``: q, attitude of body relative to LVLH, scalar first, unit norm;
* ``x[SLACK]``: a, the slack of the momentum bound ``hᵀh − h_max² + a²/2 = 0``
  (formulation S only), momentum unit.

The optimiser's model (:mod:`zpm.nominal.model`) uses the same layout in scaled
units (rate ω/ω_orb, momentum h/(J_ref ω_orb)).  The indices work on stacks
too: ``states[:, OMEGA]`` is the rate history of an ``(n, 10)`` array.
"""

from __future__ import annotations

__all__ = ["MOMENTUM", "OMEGA", "QUATERNION", "SLACK"]

OMEGA = slice(0, 3)
MOMENTUM = slice(3, 6)
QUATERNION = slice(6, 10)
SLACK = 10
