"""Sensors: what a flight can measure of the plant's true state (docs/method.md §12.1).

The plant integrates the true state ``x = [ω, h, q]``; guidance sees only
measurements, taken every ``1 / rate_hz`` seconds (measurement ``k`` at
``t_0 + k / rate_hz``):

* star tracker: ``q̃ = q ⊗ δq(η_q)``, ``η_q ~ N(0, σ_q² I)`` a small body-frame
  rotation (``attitude_deg`` is ``σ_q`` per axis, degrees);
* rate gyro: ``ω̃ = ω + b_g + η_ω``, ``η_ω ~ N(0, σ_ω² I)`` (``rate_mdeg_s``), and
  ``b_g ~ N(0, σ_b² I)`` a constant bias drawn once per sample
  (``gyro_bias_mdeg_s``);
* CMG momentum telemetry: ``h̃ = h + η_h``, ``η_h ~ N(0, σ_h² I)`` (``momentum``,
  momentum units).

Reproducibility follows :mod:`zpm.campaign.perturbations`: the noise of sample
``i`` comes from generators seeded by ``(scenario, factor, seed, i)`` through
NumPy's ``SeedSequence`` spawn keys (a stream key of its own, ``"<scenario>/<factor>/
sensors"``, so it is independent of the sample's perturbation draw).  The bias is
drawn from ``spawn_key=(key, i)``; the measurements come in blocks of
:data:`BLOCK` measurements, block ``m`` from ``spawn_key=(key, i, m)``, so the
noise of measurement ``k`` of sample ``i`` is a function of
``(scenario, factor, seed, i, k)`` alone, whatever chunk, executor or batch size
flies the sample and in whatever order measurements are asked for.

:meth:`SensorModel.none` (every noise zero) is exactly the identity: every
measurement is the true state, bit for bit.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

from zpm.attitude import from_scipy, multiply
from zpm.errors import ZpmError
from zpm.state import MOMENTUM, OMEGA, QUATERNION
from zpm.types import FloatArray

__all__ = [
    "BLOCK",
    "SENSOR_KEYS",
    "SensorError",
    "SensorModel",
    "SensorStream",
]

#: The keys of a sensor model, in the order of :class:`SensorModel`'s fields.
SENSOR_KEYS = ("attitude_deg", "rate_mdeg_s", "gyro_bias_mdeg_s", "momentum", "rate_hz")

SENSOR_UNITS: dict[str, str] = {
    "attitude_deg": "deg per axis, star tracker",
    "rate_mdeg_s": "mdeg/s per axis, gyro white noise",
    "gyro_bias_mdeg_s": "mdeg/s per axis, constant gyro bias (std)",
    "momentum": "momentum units per axis, CMG telemetry",
    "rate_hz": "Hz, measurement rate",
}

#: Largest noise a sensor model accepts, per key (a star tracker off by 10° or a gyro
#: off by 1 deg/s is no sensor the guidance can fly on; the bound keeps a typo such
#: as ``attitude_deg=1e9`` from reaching the filter).
MAX_NOISE: dict[str, float] = {
    "attitude_deg": 10.0,
    "rate_mdeg_s": 1000.0,
    "gyro_bias_mdeg_s": 1000.0,
    "momentum": 1e6,
}
#: Measurement rates accepted (Hz): from one a day to 100 Hz (a 6000-s maneuver at
#: 100 Hz is 600,000 measurements, the most a flight keeps).
RATE_HZ_RANGE = (1.0 / 86400.0, 100.0)

#: Measurements per generator block (see the module docstring).
BLOCK = 256

#: Normals drawn per measurement: attitude (3), rate (3), momentum (3).
_PER_MEASUREMENT = 9


class SensorError(ZpmError, ValueError):
    """A sensor model outside what zpm accepts; one line naming the key and the fix."""


def _number(key: str, value: object) -> float:
    if isinstance(value, str):
        try:
            value = float(value)
        except ValueError:
            raise SensorError(f"noise: {key} must be a number, got {value!r}") from None
    if isinstance(value, bool | np.bool_) or not isinstance(
        value, int | float | np.integer | np.floating
    ):
        raise SensorError(f"noise: {key} must be a number, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class SensorModel:
    """Sensor noise of a flight (module docstring); all zero by default.

    attitude_deg : star-tracker noise, σ per axis (deg)
    rate_mdeg_s : gyro white noise, σ per axis per measurement (mdeg/s)
    gyro_bias_mdeg_s : σ of the constant gyro bias drawn per sample (mdeg/s)
    momentum : CMG momentum telemetry noise, σ per axis (momentum units)
    rate_hz : measurement rate (Hz)

    Raises :class:`SensorError` naming the key on a negative, non-finite or too
    large value.
    """

    attitude_deg: float = 0.0
    rate_mdeg_s: float = 0.0
    gyro_bias_mdeg_s: float = 0.0
    momentum: float = 0.0
    rate_hz: float = 1.0

    def __post_init__(self) -> None:
        for key in SENSOR_KEYS:
            value = _number(key, getattr(self, key))
            object.__setattr__(self, key, value)
            if not math.isfinite(value):
                raise SensorError(f"noise: {key} must be finite ({SENSOR_UNITS[key]}), got {value}")
            if key == "rate_hz":
                lo, hi = RATE_HZ_RANGE
                if not lo <= value <= hi:
                    raise SensorError(
                        f"noise: rate_hz must be between {lo:.3g} and {hi:g} Hz, got {value:g}"
                    )
            elif value < 0.0:
                raise SensorError(
                    f"noise: {key} must be zero or positive ({SENSOR_UNITS[key]}), got {value:g}"
                )
            elif value > MAX_NOISE[key]:
                raise SensorError(
                    f"noise: {key} = {value:g} is beyond any usable sensor; use at most "
                    f"{MAX_NOISE[key]:g} ({SENSOR_UNITS[key]})"
                )

    @classmethod
    def none(cls) -> SensorModel:
        """Perfect sensors: every measurement is the true state, bit for bit."""
        return cls()

    @classmethod
    def from_items(cls, items: Iterable[tuple[str, object]]) -> SensorModel:
        """A model from ``(key, value)`` pairs, e.g. parsed ``--noise KEY=VALUE`` options.

        Values may be numbers or strings; a key given twice or not in
        :data:`SENSOR_KEYS` raises :class:`SensorError`.  Keys not given stay zero
        (``rate_hz``: 1 Hz).
        """
        given: dict[str, float] = {}
        for key, value in items:
            if key not in SENSOR_KEYS:
                raise SensorError(
                    f"noise: unknown key {key!r}; use one of {', '.join(SENSOR_KEYS)}"
                )
            if key in given:
                raise SensorError(f"noise: {key} is given twice; give each key once")
            given[key] = _number(key, value)
        return cls(**given)

    @classmethod
    def from_mapping(cls, values: Mapping[str, object]) -> SensorModel:
        """A model from a mapping such as :meth:`as_dict`'s (a stored campaign's settings)."""
        return cls.from_items(values.items())

    def as_dict(self) -> dict[str, float]:
        """The model's noise levels by field name, in their units."""
        return asdict(self)

    @property
    def is_zero(self) -> bool:
        """No noise at all: measurements are the truth and navigation is not needed."""
        return (
            self.attitude_deg == self.rate_mdeg_s == self.gyro_bias_mdeg_s == 0.0 == (self.momentum)
        )

    @property
    def interval(self) -> float:
        """Time between measurements (s)."""
        return 1.0 / self.rate_hz

    @property
    def sigma_attitude(self) -> float:
        """σ_q (rad)."""
        return math.radians(self.attitude_deg)

    @property
    def sigma_rate(self) -> float:
        """σ_ω (rad/s)."""
        return math.radians(self.rate_mdeg_s * 1e-3)

    @property
    def sigma_bias(self) -> float:
        """σ_b (rad/s)."""
        return math.radians(self.gyro_bias_mdeg_s * 1e-3)

    @property
    def sigma_momentum(self) -> float:
        """σ_h (momentum units)."""
        return self.momentum

    def stream(
        self, scenario: str, factor: str, seed: int, indices: ArrayLike | range
    ) -> SensorStream:
        """The measurement generator of samples ``indices`` (see :class:`SensorStream`)."""
        return SensorStream(self, scenario, factor, seed, indices)


def _stream_key(scenario: str, factor: str) -> int:
    return zlib.crc32(f"{scenario}/{factor}/sensors".encode())


class SensorStream:
    """Measurements of ``S`` samples (leading axis), reproducible sample by sample.

    ``indices`` are the samples' campaign indices (a single flight: ``[0]``, or
    the sample it reproduces).  :meth:`measure` takes measurement number ``k`` of
    the true states ``x`` (S, 10); :meth:`measure_one` the same for one flight
    (10,) of a one-sample stream; :meth:`measure_history` a whole sampled history.
    ``gyro_bias`` (S, 3) is each sample's constant gyro bias (rad/s).
    """

    def __init__(
        self, model: SensorModel, scenario: str, factor: str, seed: int, indices: ArrayLike | range
    ) -> None:
        self.model = model
        self.indices = np.atleast_1d(np.asarray(indices, dtype=np.int64))
        self.samples = int(self.indices.size)
        self._key = _stream_key(str(scenario), str(factor))
        self._seed = int(seed)
        self._blocks: dict[int, FloatArray] = {}
        self._terms: dict[int, tuple[FloatArray, FloatArray, FloatArray]] = {}
        self.gyro_bias = np.zeros((self.samples, 3))
        if model.sigma_bias > 0.0:
            for row, i in enumerate(self.indices):
                rng = np.random.default_rng(
                    np.random.SeedSequence(self._seed, spawn_key=(self._key, int(i)))
                )
                self.gyro_bias[row] = rng.standard_normal(3) * model.sigma_bias

    def _block(self, m: int) -> FloatArray:
        """Unit normals of block ``m``: (S, BLOCK, 9); only the latest block is kept."""
        got = self._blocks.get(m)
        if got is None:
            got = np.empty((self.samples, BLOCK, _PER_MEASUREMENT))
            for row, i in enumerate(self.indices):
                rng = np.random.default_rng(
                    np.random.SeedSequence(self._seed, spawn_key=(self._key, int(i), int(m)))
                )
                got[row] = rng.standard_normal((BLOCK, _PER_MEASUREMENT))
            self._blocks = {m: got}
        return got

    def _block_terms(self, m: int) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Block ``m``'s noise as :meth:`_apply` adds it: ``σ_ω η_ω`` and ``σ_h η_h``
        (S, BLOCK, 3) and ``δq(σ_q η_q)`` (S, BLOCK, 4); only the latest block is kept.

        Computed once a block rather than once a call: each is elementwise (SciPy's
        ``from_rotvec`` row by row), so a block's rows are the bits a call's would be.
        """
        got = self._terms.get(m)
        if got is None:
            eta, mdl = self._block(m), self.model
            rotvec = mdl.sigma_attitude * eta[..., 0:3]
            dq = from_scipy(Rotation.from_rotvec(rotvec.reshape(-1, 3))).reshape(
                rotvec.shape[:-1] + (4,)
            )
            got = (mdl.sigma_rate * eta[..., 3:6], mdl.sigma_momentum * eta[..., 6:9], dq)
            self._terms = {m: got}
        return got

    def _terms_of(self, first: int, count: int) -> tuple[FloatArray, ...]:
        """:meth:`_block_terms` of measurements ``first, ..., first + count − 1`` (S, K, ·)."""
        if first < 0:
            raise SensorError("noise: measurement numbers start at 0")
        if count == 0:
            return tuple(t[:, :0] for t in self._block_terms(first // BLOCK))
        parts: list[tuple[FloatArray, ...]] = []
        k, stop = first, first + count
        while k < stop:
            m = k // BLOCK
            end = min(stop, (m + 1) * BLOCK)
            parts.append(tuple(t[:, k - m * BLOCK : end - m * BLOCK] for t in self._block_terms(m)))
            k = end
        if len(parts) == 1:
            return parts[0]
        return tuple(np.concatenate(ts, axis=1) for ts in zip(*parts, strict=True))

    def noise(self, k: int | ArrayLike) -> FloatArray:
        """Unit normals of measurement(s) ``k``: (S, 9) for an int, (S, K, 9) for an array."""
        ks = np.asarray(k, dtype=np.int64)
        if np.any(ks < 0):
            raise SensorError("noise: measurement numbers start at 0")
        flat = np.atleast_1d(ks)
        out = np.empty((self.samples, flat.size, _PER_MEASUREMENT))
        for m in np.unique(flat // BLOCK):
            sel = flat // BLOCK == m
            out[:, sel] = self._block(int(m))[:, flat[sel] % BLOCK]
        return out[:, 0] if ks.ndim == 0 else out

    def measure(self, k: int, x: ArrayLike) -> FloatArray:
        """Measurement ``k`` of the true states ``x`` (S, 10): ``[ω̃, h̃, q̃]`` (S, 10)."""
        xs = np.asarray(x, dtype=float).reshape(self.samples, 10)
        return self._apply(self._terms_of(int(k), 1), xs[:, None])[:, 0]

    def measure_one(self, k: int, x: ArrayLike) -> FloatArray:
        """Single-flight form of :meth:`measure`: (10,) → (10,) (a one-sample stream)."""
        if self.samples != 1:
            raise SensorError(
                f"noise: measure_one needs a one-sample stream, this has {self.samples}"
            )
        return self.measure(k, np.asarray(x, dtype=float)[None])[0]

    def measure_history(self, states: ArrayLike, first: int = 0) -> FloatArray:
        """Measurements ``first, first + 1, ...`` of sampled true states (S, K, 10) or (K, 10).

        A (K, 10) history needs a one-sample stream and returns (K, 10).
        """
        xs = np.asarray(states, dtype=float)
        single = xs.ndim == 2
        if single:
            if self.samples != 1:
                raise SensorError(
                    f"noise: a (K, 10) history needs a one-sample stream, this has {self.samples}"
                )
            xs = xs[None]
        out = self._apply(self._terms_of(int(first), xs.shape[1]), xs)
        return out[0] if single else out

    def _apply(self, terms: tuple[FloatArray, ...], x: FloatArray) -> FloatArray:
        """``[ω + b + σ_ω η, h + σ_h η, q ⊗ δq(σ_q η)]`` of states (S, K, 10), given
        :meth:`_terms_of`; a zero σ leaves its part untouched.
        """
        m = self.model
        rate, momentum, dq = terms
        out = np.array(x, dtype=float, copy=True)
        if m.sigma_rate > 0.0 or m.sigma_bias > 0.0:
            out[..., OMEGA] = x[..., OMEGA] + self.gyro_bias[:, None, :] + rate
        if m.sigma_momentum > 0.0:
            out[..., MOMENTUM] = x[..., MOMENTUM] + momentum
        if m.sigma_attitude > 0.0:
            out[..., QUATERNION] = multiply(x[..., QUATERNION], dq)
        return out
