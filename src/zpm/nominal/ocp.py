"""The structure of a fixed-time optimal control problem (:mod:`zpm.nominal.transcription`).

A problem is given as CasADi functions of one node's state ``x`` (n),
control ``u`` (m) and a parameter vector ``p`` (see the transcription's
module docstring for the NLP they make).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca


@dataclass(frozen=True)
class OCP:
    """Structure of a fixed-time optimal control problem (see :mod:`zpm.nominal.transcription`).

    ``path_lower`` / ``path_upper`` are the bounds of ``path`` (equal for an
    equality; ``-inf`` for a one-sided inequality).
    """

    n_states: int
    n_controls: int
    n_params: int
    dynamics: ca.Function
    running_cost: ca.Function
    initial: ca.Function
    terminal: ca.Function
    path: ca.Function | None = None
    path_lower: tuple[float, ...] = ()
    path_upper: tuple[float, ...] = ()
    #: free static parameters ``v`` (decision variables, not functions of time):
    #: the node functions then receive ``[p; v]``; ``free_cost(v, p)`` is added to
    #: the objective and ``free_constraint(v, p)`` bounded by ``free_lower/upper``
    n_free: int = 0
    free_cost: ca.Function | None = None
    free_constraint: ca.Function | None = None
    free_lower: tuple[float, ...] = ()
    free_upper: tuple[float, ...] = ()

    @property
    def n_path(self) -> int:
        """Number of path-constraint rows (0 without a path function)."""
        return 0 if self.path is None else int(self.path.size1_out(0))
