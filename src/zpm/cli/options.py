"""The options several ``zpm`` commands share: value types, help texts, declarations.

An option that several commands take is declared once here (name, type, default,
metavar); a factory's arguments are what differs between the commands: the help text
and, where given, the default or the type.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import click

from zpm import modes
from zpm.modes import DEFAULT_UPDATE_INTERVAL_S, GUIDANCE, OPEN, described
from zpm.nominal.model import FORMULATION_ALIASES, FORMULATIONS
from zpm.options import Options
from zpm.scenario import NODES_RANGE

DEFAULT_OUT_ROOT = Path("zpm-out")
CAMPAIGN_EXECUTORS = ("local", "dask")
DEFAULT_CAMPAIGN_SAMPLES = 250


# ---------------------------------------------------------------------------
# option types


class Vector3(click.ParamType):
    """Three comma-separated finite numbers, e.g. ``2.23,-2.48,-2.98``."""

    name = "X,Y,Z"

    def convert(
        self, value: Any, param: click.Parameter | None, ctx: click.Context | None
    ) -> tuple[float, float, float]:
        """``value`` (``X,Y,Z``) as three finite floats; anything else fails naming the form."""
        if isinstance(value, tuple):
            return value
        parts = str(value).split(",")
        if len(parts) != 3:
            self.fail(
                f"expected three comma-separated numbers like 1.5,-2,0, got {value!r}", param, ctx
            )
        try:
            numbers = tuple(float(p) for p in parts)
        except ValueError:
            self.fail(f"expected three comma-separated numbers, got {value!r}", param, ctx)
        if not all(math.isfinite(x) for x in numbers):
            self.fail(f"numbers must be finite, got {value!r}", param, ctx)
        return numbers  # type: ignore[return-value]


class PositiveSeconds(click.ParamType):
    """A finite number > 0."""

    name = "SECONDS"

    def convert(
        self, value: Any, param: click.Parameter | None, ctx: click.Context | None
    ) -> float:
        """``value`` as a finite number of seconds > 0."""
        try:
            number = float(value)
        except (TypeError, ValueError):
            self.fail(f"expected a number of seconds, got {value!r}", param, ctx)
        if not math.isfinite(number) or number <= 0.0:
            self.fail(f"must be a finite number > 0, got {value!r}", param, ctx)
        return number


class RangeItem(click.ParamType):
    """``KEY=VALUE``: a campaign range half-width, e.g. ``attitude_deg=4``."""

    name = "KEY=VALUE"

    def convert(
        self, value: Any, param: click.Parameter | None, ctx: click.Context | None
    ) -> tuple[str, float]:
        """``value`` (``KEY=VALUE``) as ``(key, number)``."""
        if isinstance(value, tuple):
            return value
        key, sep, number = str(value).partition("=")
        key = key.strip()
        if not sep or not key:
            self.fail(f"expected KEY=VALUE such as attitude_deg=4, got {value!r}", param, ctx)
        try:
            half_width = float(number)
        except ValueError:
            self.fail(f"expected a number after {key}=, got {number.strip()!r}", param, ctx)
        return key, half_width


class UpdateInterval(click.ParamType):
    """Seconds between guidance updates (a finite number > 0), or ``initial`` (t_0 only)."""

    name = "SECONDS|initial"

    def convert(
        self, value: Any, param: click.Parameter | None, ctx: click.Context | None
    ) -> float | None:
        """``value`` as a time in seconds, or ``None`` for ``initial``."""
        if value is None or isinstance(value, float):
            return value
        text = str(value).strip()
        if text.lower() == "initial":
            return None
        try:
            number = float(text)
        except ValueError:
            self.fail(
                f"expected a number of seconds > 0 or 'initial' (update at t0 only), got {value!r}",
                param,
                ctx,
            )
        if not math.isfinite(number) or number <= 0.0:
            self.fail(
                f"must be a finite number of seconds > 0 or 'initial', got {value!r}", param, ctx
            )
        return number


class Weights(click.ParamType):
    """A number or a comma-separated list of finite numbers (MPC diagonal weights)."""

    name = "V[,V...]"

    def convert(
        self, value: Any, param: click.Parameter | None, ctx: click.Context | None
    ) -> tuple[float, ...]:
        """``value`` (``V[,V...]``) as a tuple of finite floats."""
        if isinstance(value, tuple):
            return value
        try:
            numbers = tuple(float(p) for p in str(value).split(","))
        except ValueError:
            self.fail(f"expected a number or comma-separated numbers, got {value!r}", param, ctx)
        if not all(math.isfinite(x) for x in numbers):
            self.fail(f"weights must be finite, got {value!r}", param, ctx)
        return numbers


VECTOR3 = Vector3()
POSITIVE_SECONDS = PositiveSeconds()
RANGE_ITEM = RangeItem()
UPDATE_INTERVAL = UpdateInterval()
WEIGHTS = Weights()


class Formulation(click.Choice):
    """A formulation name (zpm.nominal.model.FORMULATIONS); an old alias such as ``zpm``
    is accepted and read as its canonical name (not listed in the help).
    """

    def __init__(self) -> None:
        super().__init__(FORMULATIONS)

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        """``value`` as its canonical formulation name (an alias is read as its name)."""
        if isinstance(value, str):
            value = FORMULATION_ALIASES.get(value, value)
        return super().convert(value, param, ctx)


FORMULATION = Formulation()

GUIDANCE_MODES = GUIDANCE
GUIDANCE_HELP = (
    "Closed-loop guidance (docs/corrections.md): "
    + ", ".join(described(m) for m in GUIDANCE)
    + f". Anything but {OPEN} needs a formulation-slack nominal (the default then)."
)
UPDATE_HELP = (
    "Seconds between guidance updates from t0 (> 0), or 'initial' for one update at t0 only. "
    "Ignored with --guidance open."
)

ORDER_HELP = (
    f"LGL order N of the transcription: the NLP has N+1 nodes. Same meaning as "
    f"solver.nodes in a scenario file; {NODES_RANGE[0]} <= N <= {NODES_RANGE[1]}. "
    "Default: the scenario's solver.nodes."
)


# ---------------------------------------------------------------------------
# shared options

_F = TypeVar("_F", bound=Callable[..., Any])

FORCE_HELP = "Overwrite existing results in DIR."

SCENARIO_ARGUMENT = click.argument("scenario_ref", metavar="SCENARIO")

COMMAND_INTERVAL_OPTION = click.option(
    "--command-interval",
    type=POSITIVE_SECONDS,
    help="Zero-order-hold interval of the attitude/rate commands, s (> 0). "
    "Default: the scenario's controller.command_interval.",
)


def out_option(help_text: str, default: Path | None = None) -> Callable[[_F], _F]:
    """``--out DIR``; only with a ``default`` is one set (and shown)."""
    shown: dict[str, Any] = {} if default is None else {"default": default, "show_default": True}
    return click.option(
        "--out",
        type=click.Path(file_okay=False, path_type=Path),
        metavar="DIR",
        help=help_text,
        **shown,
    )


def force_option(help_text: str = FORCE_HELP) -> Callable[[_F], _F]:
    """``--force``: overwrite existing outputs."""
    return click.option("--force", is_flag=True, help=help_text)


def noise_option(help_text: str) -> Callable[[_F], _F]:
    """``--noise KEY=VALUE`` (repeatable): the sensor model's keys (docs/method.md §12)."""
    return click.option(
        "--noise", "noise_items", type=RANGE_ITEM, multiple=True, metavar="KEY=VALUE",
        help=help_text,
    )  # fmt: skip


def resume_option(help_text: str) -> Callable[[_F], _F]:
    """``--resume``: continue from what an earlier run stored."""
    return click.option("--resume", is_flag=True, help=help_text)


def declared_option(
    kind: type[Options], name: str, value_type: Any = None, metavar: str = "N", **extra: Any
) -> Callable[[_F], _F]:
    """The option of ``kind``'s field ``name`` as declared (:mod:`zpm.options`): its flag,
    its default (shown unless ``None``) and its doc as the help (``{modes}``: the
    registered guidance modes).
    """
    decl = kind.declaration(name)
    default = next(d for n, _, d in kind.declarations() if n == name)
    assert decl.flag is not None
    if isinstance(default, tuple):
        default = ",".join(default)
    shown: dict[str, Any] = {} if default is None else {"default": default, "show_default": True}
    named_only = [m for m in GUIDANCE if m not in modes.study_default()]
    text = decl.doc.replace("{modes}", ", ".join(GUIDANCE))
    text = text.replace("{named_only}", ", ".join(named_only) or "none")
    return click.option(decl.flag, type=value_type, metavar=metavar, help=text, **shown, **extra)


def nominal_option(help_text: str) -> Callable[[_F], _F]:
    """``--nominal DIR``: a solved nominal.json (or that file), verified on load."""
    return click.option(
        "--nominal", "nominal_path", type=click.Path(path_type=Path), metavar="DIR", help=help_text
    )


def formulation_option(help_text: str, default: str | None = None) -> Callable[[_F], _F]:
    """``--formulation``; a ``default`` other than None is shown in the help."""
    return click.option(
        "--formulation",
        type=FORMULATION,
        default=default,
        show_default=True if default is not None else None,
        help=help_text,
    )


def order_option(help_text: str = ORDER_HELP) -> Callable[[_F], _F]:
    """``--order N`` (the LGL order), and ``--nodes N``, its deprecated alias (hidden; a
    one-line warning on stderr); the command receives ``order``.
    """

    def decorate(f: _F) -> _F:
        @functools.wraps(f)
        def merged(*args: Any, nodes: int | None, **kwargs: Any) -> Any:
            if nodes is not None:
                if kwargs.get("order") is not None:
                    raise click.UsageError("--nodes is the deprecated alias of --order; pass one")
                click.echo(
                    "zpm: warning: --nodes is deprecated; use --order (the same LGL order N)",
                    err=True,
                )
                kwargs["order"] = nodes
            return f(*args, **kwargs)

        merged = click.option(
            "--nodes", "nodes", type=click.IntRange(*NODES_RANGE), metavar="N", hidden=True
        )(merged)
        return click.option(  # type: ignore[return-value]
            "--order", "order", type=click.IntRange(*NODES_RANGE), metavar="N", help=help_text
        )(merged)

    return decorate


def _with_default(
    name: str, value_type: Any, default: Any, help_text: str, **extra: Any
) -> Callable[[_F], _F]:
    """An option with a default, shown in the help."""
    return click.option(
        name, type=value_type, default=default, show_default=True, help=help_text, **extra
    )


class ModeChoice(click.Choice):
    """A guidance mode: the choices are the registry's (zpm.modes), read when used, so a
    registered mode is a choice of every command.
    """

    def __init__(self) -> None:
        super().__init__(())

    @property
    def choices(self) -> tuple[str, ...]:
        """The registered guidance modes (zpm.modes), read when used."""
        return tuple(GUIDANCE)

    @choices.setter
    def choices(self, _: object) -> None:
        pass


def guidance_option(help_text: str = GUIDANCE_HELP) -> Callable[[_F], _F]:
    """``--guidance MODE``, default open loop."""
    return _with_default("--guidance", ModeChoice(), OPEN, help_text)


def update_interval_option(help_text: str = UPDATE_HELP) -> Callable[[_F], _F]:
    """``--update-interval SECONDS|initial``, s between guidance updates."""
    default = str(DEFAULT_UPDATE_INTERVAL_S)
    return _with_default("--update-interval", UPDATE_INTERVAL, default, help_text)


def seed_option(help_text: str = "Seed.") -> Callable[[_F], _F]:
    """``--seed S``, default 0."""
    return _with_default("--seed", click.IntRange(min=0), 0, help_text, metavar="S")


def samples_option(help_text: str, value_type: click.ParamType | type[int]) -> Callable[[_F], _F]:
    """``--samples N``; ``value_type`` differs on purpose: 'campaign' takes a plain int and
    checks the range itself (its own message, with the store's upper limit).
    """
    default = DEFAULT_CAMPAIGN_SAMPLES
    return _with_default("--samples", value_type, default, help_text, metavar="N")


def executor_option(help_text: str) -> Callable[[_F], _F]:
    """``--executor``: where a campaign's chunks run, default local."""
    return _with_default("--executor", click.Choice(CAMPAIGN_EXECUTORS), "local", help_text)


def count_option(
    name: str, help_text: str, default: int | None = None, metavar: str = "N"
) -> Callable[[_F], _F]:
    """An integer option >= 1 (``--cases``, ``--repeats``, ``--chunk-size``, ...); a
    ``default`` other than None is shown in the help.
    """
    shown: dict[str, Any] = {} if default is None else {"default": default, "show_default": True}
    return click.option(name, type=click.IntRange(min=1), metavar=metavar, help=help_text, **shown)


def workers_option(help_text: str) -> Callable[[_F], _F]:
    """``--workers K``: worker processes (an integer >= 1)."""
    return count_option("--workers", help_text, metavar="K")


def mpc_weight_option(name: str, help_text: str) -> Callable[[_F], _F]:
    """``--mpc-q`` / ``--mpc-r``: MPC diagonal weights (:class:`Weights`)."""
    return click.option(name, type=WEIGHTS, metavar="V[,V...]", help=help_text)


def collected(name: str, build: Callable[..., Any], *params: str) -> Callable[[_F], _F]:
    """The command receives ``name=build(**options)`` in place of its options ``params``
    (their click names): the layers below take the run settings as the objects of
    :mod:`zpm.options`, built and checked once, here.  Apply it below the options it
    collects (nearest the function).
    """

    def decorate(f: _F) -> _F:
        @functools.wraps(f)
        def command(*args: Any, **kwargs: Any) -> Any:
            kwargs[name] = build(**{p: kwargs.pop(p) for p in params})
            return f(*args, **kwargs)

        return command  # type: ignore[return-value]

    return decorate
