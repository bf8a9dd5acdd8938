"""zpm: zero-propellant maneuvers for CMG-controlled spacecraft.

The data flows one way: a :class:`~zpm.scenario.Scenario` is turned into a
nominal optimal maneuver (:mod:`zpm.nominal`), which is flown in a nonlinear
plant (:mod:`zpm.simulate`) under a PD attitude controller fed time-tagged
commands (:mod:`zpm.control`).  Equation tags such as (D1) refer to
``shared/SPEC.md``.
"""

__version__ = "0.1.0"
