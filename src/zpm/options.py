"""Run settings, each declared once: options objects that validate on construction.

Every field of :class:`ExecutorOptions`, :class:`GuidanceOptions` and
:class:`StudySettings` is declared with :func:`setting`: its type (the annotation),
default, unit and one-line doc.  The same declaration gives

* the command line's option (:func:`click_option`: flag, default, ``--help`` text),
* the settings written to ``study.json`` / ``campaign.json`` (:meth:`Options.to_json`,
  read back by :meth:`Options.from_json`),
* the command that re-creates them (:meth:`Options.cli_args`, the study report's
  "how to reproduce").

An object is checked when it is built (:mod:`zpm.validation`): a bad field raises
:class:`~zpm.validation.ValidationError` naming it; the layers pass the objects on
and check nothing again.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, TypeVar

import numpy as np

from zpm import errors, modes, validation
from zpm.errors import CampaignError
from zpm.modes import DEFAULT_UPDATE_INTERVAL_S, OPEN

_O = TypeVar("_O", bound="Options")

#: Samples per campaign (every mode but re-optimisation): the count of the studies in
#: docs/corrections.md.
REFERENCE_SAMPLES = 250
#: Samples per re-optimisation campaign of the default study (its dearest mode); None: all.
#: Measured: docs/experiments/2026-12-22-tuned-constants.md#default_reopt_samples.
DEFAULT_REOPT_SAMPLES: int | None = 25

#: A setting's command-line words from its value (``[]``: nothing to write).
ToCli = Callable[[str, Any], list[str]]


def _plain(flag: str, value: Any) -> list[str]:
    return [] if value is None else [flag, str(value)]


def _joined(flag: str, value: Any) -> list[str]:
    return [flag, ",".join(str(v) for v in value)]


def _interval(flag: str, value: Any) -> list[str]:
    return [flag, "initial" if value is None else repr(float(value))]


def _noise(flag: str, value: Any) -> list[str]:
    """``--noise KEY=VALUE`` once per key of a sensor model's mapping (``None``: none)."""
    return [] if not value else [w for k, v in value.items() for w in (flag, f"{k}={v!r}")]


def _flag(flag: str, value: Any) -> list[str]:
    return [flag] if value else []


def _full_or(flag: str, value: Any) -> list[str]:
    return ["--full"] if value is None else [flag, str(value)]


@dataclass(frozen=True)
class Declared:
    """One setting's declaration (the dataclass field's metadata)."""

    doc: str
    unit: str = ""
    flag: str | None = None  # its command-line option; None: not on the command line
    key: str | None = None  # its JSON key (default the field name)
    to_cli: ToCli = _plain
    metavar: str | None = None
    absent: Any = None  # what a record without the key meant
    absent_given: bool = False  # False: the default


def setting(default: Any, doc: str, unit: str = "", **declared: Any) -> Any:
    """A declared field: ``default``, a one-line ``doc``, its ``unit``; ``declared``: the
    rest of its :class:`Declared` (``flag``, ``key``, ``to_cli``, ...).
    """
    return field(default=default, metadata={"zpm": Declared(doc, unit, **declared)})


@dataclass(frozen=True)
class Options:
    """Base of the options objects: declarations, JSON and command line."""

    error_prefix: ClassVar[str] = ""

    @classmethod
    def declarations(cls) -> list[tuple[str, Declared, Any]]:
        """``(field name, declaration, default)`` of every declared field, in order."""
        return [
            (f.name, f.metadata["zpm"], f.default)
            for f in dataclasses.fields(cls)
            if "zpm" in f.metadata
        ]

    @classmethod
    def declaration(cls, name: str) -> Declared:
        """The :class:`Declared` metadata (doc, unit, flag, JSON key) of field ``name``."""
        return next(d for n, d, _ in cls.declarations() if n == name)

    def to_json(self) -> dict[str, Any]:
        """The settings as JSON values, under their declared keys."""
        out: dict[str, Any] = {}
        for name, decl, _ in self.declarations():
            value = getattr(self, name)
            out[decl.key or name] = list(value) if isinstance(value, tuple) else value
        return out

    @classmethod
    def from_json(cls: type[_O], data: Mapping[str, Any]) -> _O:
        """The object whose :meth:`to_json` is ``data`` (keys it lacks: the defaults)."""
        kwargs: dict[str, Any] = {}
        for name, decl, default in cls.declarations():
            key = decl.key or name
            if key in data:
                value = data[key]
                kwargs[name] = tuple(value) if isinstance(default, tuple) else value
        return cls(**kwargs)

    def cli_args(self) -> list[str]:
        """Every command-line setting written out (defaults too: the command does not
        depend on the defaults of the version that runs it).
        """
        return self.cli_args_of(self.to_json())

    @classmethod
    def cli_args_of(cls, data: Mapping[str, Any]) -> list[str]:
        """:meth:`cli_args` of settings read from JSON (:meth:`to_json`'s keys; a key
        ``data`` lacks: its default), written as recorded, without checking them.
        """
        words: list[str] = []
        for name, decl, default in cls.declarations():
            if decl.flag is not None:
                missing = decl.absent if decl.absent_given else default
                words += decl.to_cli(decl.flag, data.get(decl.key or name, missing))
        return words


# ---------------------------------------------------------------------------
# how a campaign is run, checked (ExecutorOptions, zpm.campaign.runner.run_campaign):
# each raises a one-line CampaignError naming the argument

#: Largest sample count the 9-digit chunk names of a campaign store can hold.
MAX_SAMPLES = 999_999_999
#: The executors a campaign runs on.
EXECUTORS = ("local", "dask")
#: Longest accepted wait for a scheduler, s (an hour; a longer one is a typo, not a wait).
MAX_CONNECT_TIMEOUT_S = 3600.0


def _is_int(value: object) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_)


def _is_real(value: object) -> bool:
    return (_is_int(value) or isinstance(value, float | np.floating)) and math.isfinite(
        float(value)  # type: ignore[arg-type]
    )


def check_executor(
    executor: object = "local",
    workers: object = None,
    scheduler: object = None,
    chunk_size: object = None,
) -> None:
    """How a campaign is run (executor, workers, scheduler, chunk size); CampaignError."""
    if executor not in EXECUTORS:
        raise CampaignError(
            f"executor: unknown executor {executor!r}; use one of {', '.join(EXECUTORS)}"
        )
    if workers is not None and (not _is_int(workers) or int(workers) < 1):  # type: ignore[call-overload]
        raise CampaignError(f"workers: must be an integer >= 1, got {workers!r}")
    if chunk_size is not None and (not _is_int(chunk_size) or int(chunk_size) < 1):  # type: ignore[call-overload]
        raise CampaignError(f"chunk_size: must be an integer >= 1, got {chunk_size!r}")
    if scheduler is not None:
        if executor != "dask":
            raise CampaignError(
                "scheduler: only the dask executor uses a scheduler",
                reason=errors.SCHEDULER_NEEDS_DASK,
            )
        if not isinstance(scheduler, str) or not scheduler.strip():
            raise CampaignError(
                f"scheduler: give an address such as tcp://HOST:8786, got {scheduler!r}"
            )
        if workers is not None:
            raise CampaignError(
                "workers: a scheduler's workers are started with `dask worker`",
                reason=errors.WORKERS_WITH_SCHEDULER,
            )


def check_connect_timeout(seconds: object) -> None:
    """A Dask connect timeout must be a number of seconds in (0, MAX_CONNECT_TIMEOUT_S]."""
    if not _is_real(seconds) or not 0.0 < seconds <= MAX_CONNECT_TIMEOUT_S:  # type: ignore[operator]
        shown = f"{seconds:g}" if _is_real(seconds) else repr(seconds)
        raise CampaignError(
            f"connect_timeout: must be a number of seconds in (0, {MAX_CONNECT_TIMEOUT_S:g}], "
            f"got {shown}"
        )


def check_sample_count(samples: object, name: str = "samples") -> None:
    """A sample count must be an integer from 1 to :data:`MAX_SAMPLES` (CampaignError
    naming ``name``).
    """
    if not _is_int(samples) or not 1 <= int(samples) <= MAX_SAMPLES:  # type: ignore[call-overload]
        raise CampaignError(
            f"{name}: must be an integer from 1 to {MAX_SAMPLES:,}, got {samples!r}"
        )


def _int_or_none(value: object, name: str) -> None:
    if value is not None:
        check_sample_count(value, name)


@dataclass(frozen=True)
class ExecutorOptions(Options):
    """How a campaign is run; never what it computes (docs/campaigns.md)."""

    executor: str = setting(
        "local", "local: a process pool; dask: a Dask cluster", flag="--executor"
    )
    workers: int | None = setting(
        None, "worker processes (default: the CPU count)", flag="--workers"
    )
    scheduler: str | None = setting(None, "address of a running Dask scheduler", flag="--scheduler")
    chunk_size: int | None = setting(
        None, "samples per chunk (default: about two chunks per worker)", flag="--chunk-size"
    )
    connect_timeout_s: float = setting(
        10.0, "how long to wait for the Dask scheduler and its first worker", "s"
    )
    progress: bool | None = setting(
        None, "progress bar on stderr (None: only when stderr is a terminal)"
    )

    def __post_init__(self) -> None:
        with _as_validation():
            check_executor(self.executor, self.workers, self.scheduler, self.chunk_size)
            check_connect_timeout(self.connect_timeout_s)
        if self.progress is not None and not isinstance(self.progress, bool):
            raise validation.ValidationError(
                f"progress: must be True, False or None, got {self.progress!r}"
            )


@dataclass(frozen=True)
class GuidanceOptions(Options):
    """The guidance of a flight or campaign (docs/corrections.md)."""

    mode: str = setting(OPEN, "guidance mode (zpm.modes)", flag="--guidance")
    update_interval: float | None = setting(
        DEFAULT_UPDATE_INTERVAL_S,
        "seconds between guidance updates from t0; None: one update at t0",
        "s",
        flag="--update-interval",
        key="update_interval_s",
        to_cli=_interval,
    )
    q: Any = setting(None, "MPC state weight Q (mpc modes only)")
    r: Any = setting(None, "MPC control weight R (mpc modes only)")
    solver: str = setting("fast", "TPBVP solver of the linear laws")
    noise: Any = setting(
        None,
        "sensor noise of the guided flights, zpm.sensors keys (docs/method.md §12); "
        "None: perfect sensors",
        flag="--noise",
        to_cli=_noise,
        metavar="KEY=VALUE",
    )

    def __post_init__(self) -> None:
        try:
            modes.get(self.mode)
        except modes.ModeError as err:
            raise validation.ValidationError(str(err)) from None
        validation.check_update_interval_value(self.update_interval)
        validation.check_weights_apply(self.mode, self.q, self.r)
        validation.check_solver(self.solver, self.mode)
        if self.noise is not None:
            from zpm.sensors import SensorError, SensorModel

            if not isinstance(self.noise, Mapping):
                raise validation.ValidationError(
                    f"noise: must be a mapping of zpm.sensors keys, got {self.noise!r}"
                )
            try:
                model = SensorModel.from_mapping(self.noise)
            except SensorError as err:
                raise validation.ValidationError(str(err)) from None
            object.__setattr__(self, "noise", None if model.is_zero else model.as_dict())

    @property
    def sensors(self) -> Any:
        """The :class:`zpm.sensors.SensorModel` of ``noise`` (``None``: perfect sensors)."""
        from zpm.sensors import SensorModel

        return None if self.noise is None else SensorModel.from_mapping(self.noise)

    def check_for(self, command_interval: float, duration: float) -> float | None:
        """The update interval against a flight's command grid and ``duration``, s
        (:func:`zpm.validation.check_update_interval`): the entries (the commands, the
        study) check it here, once, before any work; on its own it was checked when built.
        """
        return validation.check_update_interval(self.update_interval, command_interval, duration)


@dataclass(frozen=True)
class StudySettings(Options):
    """What a study flies (docs/campaigns.md "Studies"); its guidance and executor apart."""

    samples: int = setting(
        REFERENCE_SAMPLES,
        "Samples per campaign (re-optimisation: see --reopt-samples).",
        flag="--samples",
    )
    window_samples: int | None = setting(
        None, "Samples per window campaign. Default: --samples.", flag="--window-samples"
    )
    seed: int = setting(
        0, "Seed shared by every campaign (each factor draws its own stream).", flag="--seed"
    )
    modes: tuple[str, ...] = setting(
        modes.study_default(),
        "Guidance modes to fly, comma-separated, open first: any of {modes}. study.json names "
        "the recommended one. Flown only when named (an NLP per sample and update): "
        "{named_only}.",
        flag="--modes",
        to_cli=_joined,
    )
    reopt_samples: int | None = setting(
        DEFAULT_REOPT_SAMPLES,
        "Samples per re-optimisation campaign, the first ones of each (one capped NLP solve "
        "per sample and update, sample by sample: the study's dearest mode).",
        flag="--reopt-samples",
        to_cli=_full_or,
        absent_given=True,  # absent: studies before the cap flew re-optimisation at full count
    )
    oracle: bool = setting(
        False,
        "Also ask the recoverability oracle (docs/method.md §11) about every sample the "
        "recommended mode fails: study.json gains 'oracle', the report the unrecoverable "
        "counts.",
        flag="--oracle",
        to_cli=_flag,
    )

    def __post_init__(self) -> None:
        with _as_validation():
            _int_or_none(self.samples, "samples")
            _int_or_none(self.window_samples, "window_samples")
            _int_or_none(self.reopt_samples, "reopt_samples")
        validation.check_seed(self.seed)
        object.__setattr__(self, "modes", validation.check_modes(self.modes))
        if not isinstance(self.oracle, bool):
            raise validation.ValidationError(f"oracle: must be True or False, got {self.oracle!r}")

    def to_json(self) -> dict[str, Any]:
        """The settings as JSON values; ``window_samples`` defaults to ``samples``."""
        out = super().to_json()
        out["window_samples"] = self.window_samples or self.samples
        return out


@contextlib.contextmanager
def _as_validation() -> Iterator[None]:
    """A campaign check's :class:`~zpm.campaign.perturbations.CampaignError` raised as the
    :class:`~zpm.validation.ValidationError` of the options object (same message).
    """
    try:
        yield
    except CampaignError as err:
        raise validation.ValidationError(str(err), reason=err.reason) from None


def study_command(scenario: str, settings: Mapping[str, Any]) -> list[str]:
    """``zpm study SCENARIO ...``: the command that re-creates a study's ``settings``
    (``study.json``'s: :class:`StudySettings` and the guidance's update interval).
    """
    decl = GuidanceOptions.declaration("update_interval")
    assert decl.flag is not None and decl.key is not None
    interval = settings.get(decl.key, DEFAULT_UPDATE_INTERVAL_S)
    words = ["zpm", "study", scenario, *StudySettings.cli_args_of(settings)]
    return words + decl.to_cli(decl.flag, interval)


__all__ = [
    "DEFAULT_REOPT_SAMPLES",
    "EXECUTORS",
    "MAX_CONNECT_TIMEOUT_S",
    "MAX_SAMPLES",
    "REFERENCE_SAMPLES",
    "Declared",
    "ExecutorOptions",
    "GuidanceOptions",
    "Options",
    "StudySettings",
    "check_connect_timeout",
    "check_executor",
    "check_sample_count",
    "setting",
    "study_command",
]
