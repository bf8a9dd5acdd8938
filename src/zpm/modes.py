"""Guidance modes: one registry, each mode declared once (no numerical imports here).

A :class:`Mode` says what a guidance mode is called, what it needs and how it is
built.  The closed loop (:mod:`zpm.correction.guidance`), the campaigns, the
study, the reports, the docs' table and the command line all read the modes from
:data:`REGISTRY`: adding a mode is one :func:`register` call.

Every mode but ``open`` builds its updates through two factories with one
interface (``update(UpdateRequest) -> (Update, commands)``
for a single flight, a tuple of batch updates for a campaign), named as
``"module:function"`` so this module imports nothing numerical:

* ``single(setup)`` — a single-flight updater (:class:`zpm.correction.updates.FlightSetup`
  in, an object with ``update`` out);
* ``batch(setup)`` — a campaign's updates (:class:`zpm.campaign.setup.BatchSetup` in,
  ``(updates, per-sample problem or None)`` out).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, overload

from zpm.errors import ZpmError

#: Seconds between guidance updates unless told otherwise.
DEFAULT_UPDATE_INTERVAL_S = 1000.0


class ModeError(ZpmError, ValueError):
    """An unknown guidance mode, or a mode registered twice."""


@dataclass(frozen=True)
class Mode:
    """One guidance mode (docs/corrections.md).

    name : the mode's name on the command line and in every file
    label : how reports name it
    doc : one line for the docs' table and ``--help``
    law : the linear law it corrects through (``"noc"`` / ``"mpc"``), else ``None``
    thesis : the error is measured against the nominal itself and every plan flies
        (the thesis's exact laws); otherwise against the expected flight
    estimator : its updates are fed the model-error estimate of the flight so far
    per_sample : campaigns fly it sample by sample (adaptive single run), not batched
    solved : batched, with a convex solve per sample and update (priced so by the budget)
    single, batch : the factories (``"module:function"`` or a callable); empty for open loop
    in_study : a study flies it unless its modes are named (false: only when named)
    """

    name: str
    label: str
    doc: str
    law: str | None = None
    thesis: bool = False
    estimator: bool = False
    per_sample: bool = False
    solved: bool = False
    single: str | Callable[..., Any] = ""
    batch: str | Callable[..., Any] = ""
    in_study: bool = True

    @property
    def corrects(self) -> bool:
        """False for open loop: no update, the nominal commands all the way."""
        return bool(self.single or self.batch)

    @property
    def needs_slack(self) -> bool:
        """It corrects a formulation-S (``slack``) nominal."""
        return self.corrects

    @property
    def uses_reference(self) -> bool:
        """Its error is measured against the expected flight (not the nominal itself)."""
        return self.corrects and not self.thesis

    @property
    def batched(self) -> bool:
        """A campaign flies every sample at once through precomputed updates."""
        return not self.per_sample

    def single_factory(self) -> Callable[..., Any]:
        """The single-flight factory, imported."""
        return _resolve(self.single, self.name, "single")

    def batch_factory(self) -> Callable[..., Any]:
        """The campaign factory, imported."""
        return _resolve(self.batch, self.name, "batch")


def _resolve(ref: str | Callable[..., Any], name: str, which: str) -> Callable[..., Any]:
    if callable(ref):
        return ref
    if not ref:
        raise ModeError(f"guidance: mode {name!r} has no {which} factory (it does not correct)")
    module, _, attr = ref.partition(":")
    return getattr(importlib.import_module(module), attr)


_G = "zpm.correction.updates"
_C = "zpm.campaign.setup"

#: The registry, in the order reports list the modes.
REGISTRY: dict[str, Mode] = {}


def register(mode: Mode) -> Mode:
    """Add ``mode`` to :data:`REGISTRY` (last in the report order); ModeError if taken."""
    if mode.name in REGISTRY:
        raise ModeError(f"guidance: mode {mode.name!r} is already registered")
    REGISTRY[mode.name] = mode
    return mode


def unregister(name: str) -> None:
    """Remove a registered mode (a plug-in's, a test's)."""
    REGISTRY.pop(name, None)


def get(name: object) -> Mode:
    """The mode called ``name``; ModeError naming the known modes otherwise."""
    if isinstance(name, str) and name in REGISTRY:
        return REGISTRY[name]
    raise ModeError(f"guidance: unknown mode {name!r}; use one of {', '.join(REGISTRY)}")


def described(name: str) -> str:
    """``name (doc)``, with ``, the recommended mode`` for :data:`RECOMMENDED` (help texts)."""
    mode = get(name)
    note = ", the recommended mode" if name == RECOMMENDED else ""
    return f"{mode.name} ({mode.doc}{note})"


def markdown_table() -> str:
    """The registry as the docs' table of guidance modes (docs/corrections.md, tested)."""
    rows = ["| mode | label | what it does | needs |", "|---|---|---|---|"]
    for mode in REGISTRY.values():
        needs = ["formulation-S nominal"] if mode.needs_slack else []
        needs += ["model-error estimate"] if mode.estimator else []
        needs += [f"{mode.law.upper()} law"] if mode.law else []
        doc = mode.doc + ("; the recommended mode" if mode.name == RECOMMENDED else "")
        rows.append(f"| `{mode.name}` | {mode.label} | {doc} | {', '.join(needs) or '—'} |")
    return "\n".join(rows) + "\n"


def study_default() -> tuple[str, ...]:
    """The modes a study flies when none are named: those with :attr:`Mode.in_study`."""
    return tuple(m.name for m in REGISTRY.values() if m.in_study)


def names() -> tuple[str, ...]:
    """Every registered mode's name, in report order."""
    return tuple(REGISTRY)


class _Names(Sequence[str]):
    """Registered names, read live (so a registered mode shows in the CLI's choices):
    every mode's, or those ``source`` gives.
    """

    def __init__(self, source: Callable[[], tuple[str, ...]] = names) -> None:
        self._source = source

    def __len__(self) -> int:
        return len(self._source())

    @overload
    def __getitem__(self, i: int) -> str: ...
    @overload
    def __getitem__(self, i: slice) -> Sequence[str]: ...
    def __getitem__(self, i: int | slice) -> str | Sequence[str]:
        return self._source()[i]

    def __iter__(self) -> Iterator[str]:
        return iter(self._source())

    def __contains__(self, value: object) -> bool:
        return value in self._source()

    def __repr__(self) -> str:
        return repr(self._source())


class _View(Mapping[str, str]):
    """A mode attribute by name, read live from the registry (modes where it is set)."""

    def __init__(self, attribute: Callable[[Mode], str | None]) -> None:
        self._attribute = attribute

    def _items(self) -> dict[str, str]:
        out = {}
        for name, mode in REGISTRY.items():
            value = self._attribute(mode)
            if value is not None:
                out[name] = value
        return out

    def __getitem__(self, key: str) -> str:
        return self._items()[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._items())

    def __len__(self) -> int:
        return len(self._items())


#: Guidance modes, in the order reports list them (a live view of :data:`REGISTRY`).
GUIDANCE: Sequence[str] = _Names()
#: The modes a study flies when none are named (a live view: :func:`study_default`).
STUDY_MODES: Sequence[str] = _Names(study_default)
#: How reports name each mode.
LABELS: Mapping[str, str] = _View(lambda m: m.label)
#: Modes that correct through a linear law, with the law each uses.
LINEAR_LAWS: Mapping[str, str] = _View(lambda m: m.law)
#: Modes that measure the error against the nominal itself and fly every plan.
THESIS_MODES: Mapping[str, str] = _View(lambda m: m.name if m.thesis else None)

for _mode in (
    Mode("open", "open loop", "nominal commands only"),
    Mode(
        "noc", "NOC", "neighboring optimal control corrections",
        law="noc", single=f"{_G}:linear_updater", batch=f"{_C}:linear_updates",
    ),
    Mode(
        "mpc", "MPC", "linear MPC corrections",
        law="mpc", single=f"{_G}:linear_updater", batch=f"{_C}:linear_updates",
    ),
    Mode(
        "bounded", "bound-aware",
        "bound-aware convex correction with model-error estimation",
        estimator=True, solved=True, single=f"{_G}:bounded_updater", batch=f"{_C}:bounded_updates",
    ),
    Mode(
        "reopt", "re-optimisation", "warm-started re-optimisation, the benchmark",
        estimator=True, per_sample=True, single=f"{_G}:reopt_updater", batch=f"{_C}:reopt_updates",
    ),
    Mode(
        "scp", "sequential convex",
        "sequential convex re-planning about the plan in flight, hard cap below h_sat",
        estimator=True, solved=True, single=f"{_G}:scp_updater", batch=f"{_C}:scp_updates",
    ),
    Mode(
        "commands", "command re-plan",
        "re-plans the command table through the PD loop on the command grid, scp as fallback",
        estimator=True, per_sample=True, single=f"{_G}:command_updater",
        batch=f"{_C}:command_updates", in_study=False,
    ),
    Mode(
        "noc-thesis", "NOC (thesis law)", "the thesis's exact NOC law, a reference variant",
        law="noc", thesis=True, single=f"{_G}:linear_updater", batch=f"{_C}:linear_updates",
    ),
    Mode(
        "mpc-thesis", "MPC (thesis law)", "the thesis's exact MPC law, a reference variant",
        law="mpc", thesis=True, single=f"{_G}:linear_updater", batch=f"{_C}:linear_updates",
    ),
):  # fmt: skip
    register(_mode)

#: The recommended mode, default of guided flights: it fails the fewest samples of every study.
#: Measured: docs/experiments/2026-12-22-tuned-constants.md#recommended.
RECOMMENDED = "scp"
#: The open-loop mode every guided mode is judged against.
OPEN = "open"
