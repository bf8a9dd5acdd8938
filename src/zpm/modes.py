"""Guidance modes: names, labels and defaults, defined once (no numerical imports here).

The closed loop (:mod:`zpm.correction.guidance`), the campaigns, the study, the
reports and the command line all take the modes from here.
"""

from __future__ import annotations

#: Guidance modes, in the order reports list them (docs/corrections.md):
#: ``open`` nominal commands only; ``noc`` / ``mpc`` the linear laws measured against
#: the expected flight, their plans checked against the bound; ``bounded`` the
#: bound-aware convex correction with model-error estimation; ``reopt`` warm-started
#: re-optimisation (the benchmark); ``scp`` sequential convex re-planning about the
#: latest plan, with the estimate in its dynamics and a hard cap below h_sat;
#: ``noc-thesis`` / ``mpc-thesis`` the thesis's exact laws (reference variants).
GUIDANCE = ("open", "noc", "mpc", "bounded", "reopt", "scp", "noc-thesis", "mpc-thesis")
#: Modes that correct through a linear law, with the law each uses.
LINEAR_LAWS = {"noc": "noc", "mpc": "mpc", "noc-thesis": "noc", "mpc-thesis": "mpc"}
#: Modes that measure the error against the nominal itself and fly every plan.
THESIS_MODES = ("noc-thesis", "mpc-thesis")
#: How reports name each mode.
LABELS = {
    "open": "open loop",
    "noc": "NOC",
    "mpc": "MPC",
    "bounded": "bound-aware",
    "reopt": "re-optimisation",
    "scp": "sequential convex",
    "noc-thesis": "NOC (thesis law)",
    "mpc-thesis": "MPC (thesis law)",
}
#: Seconds between guidance updates unless told otherwise.
DEFAULT_UPDATE_INTERVAL_S = 1000.0
