"""Append-only on-disk store of a campaign's finished chunks (SPEC §8).

Layout, under ``out_dir/store/``::

    context.npz                          the campaign's numeric inputs (see below)
    manifest.json                        identity of the campaign (written before any chunk)
    chunk-<start:09d>-<stop:09d>.npz     one per finished chunk: samples start..stop-1

A chunk file holds one ``(stop - start,)`` float64 array per column of
:data:`zpm.campaign.evaluate.COLUMNS`.  Every file is written atomically: to
a hidden temporary file in the same directory (``.<name>.<random>.tmp``,
which never matches the chunk pattern), flushed and fsync'ed, then
``os.replace``'d onto its name and the directory fsync'ed.  A process killed
at any point therefore leaves either a complete chunk or none; a file that
still fails to load (a truncated copy, a disk error) is treated as not
finished, deleted and recomputed.

The manifest records the campaign's settings — scenario name, factor,
seed, ranges, sample count, integration step, command interval, the zpm
version — which a resume must match exactly.  ``context.npz`` records the
numbers every sample is flown with: the nominal's commands and initial
state, the plant and controller constants and the target.  A resume
rebuilds its context from the scenario and a re-solved nominal, whose
commands need not be bit-identical to the first run's (the nominal's
interpolation goes through BLAS, whose last bits can depend on memory
alignment): the rebuilt numbers must agree with the stored ones to
:data:`INPUT_RTOL` relative — a different nominal is refused, naming the
array — and the stored numbers are then flown, so resumed chunks are
bit-identical to those of an uninterrupted run.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import re
import secrets
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import NDArray

from zpm import __version__
from zpm.campaign.evaluate import COLUMNS, CampaignContext
from zpm.campaign.perturbations import CampaignError
from zpm.control import Commands
from zpm.simulate import Target

FloatArray = NDArray[np.float64]

STORE_FORMAT = "zpm-campaign-store"
STORE_VERSION = 1
MANIFEST_NAME = "manifest.json"
#: Largest sample count the 9-digit chunk names can hold.
MAX_SAMPLES = 999_999_999
_CHUNK_RE = re.compile(r"^chunk-(\d{9})-(\d{9})\.npz$")

#: Manifest keys compared (exactly) on resume, in the order differences are reported.
IDENTITY_KEYS = (
    "format",
    "version",
    "scenario",
    "factor",
    "seed",
    "ranges",
    "samples",
    "step_s",
    "command_interval_s",
    "guidance",
    "update_interval_s",
    "zpm_version",
)
CONTEXT_NAME = "context.npz"
#: How closely a resumed run's numeric inputs must match the stored ones
#: (max |difference| / max |stored value|, per array).  Re-solving the same
#: nominal reproduces its commands to a few ulps (~1e-16); another nominal
#: differs by many orders of magnitude more.
INPUT_RTOL = 1e-12


def chunk_name(start: int, stop: int) -> str:
    """File name of the chunk holding samples ``start .. stop-1``."""
    return f"chunk-{start:09d}-{stop:09d}.npz"


def command_interval_of(ctx: CampaignContext) -> float:
    """The hold interval of the context's commands (s); the horizon if there is one command."""
    times = ctx.commands.times
    return float(times[1] - times[0]) if times.size > 1 else float(ctx.tf - ctx.t0)


def context_arrays(ctx: CampaignContext) -> dict[str, FloatArray]:
    """The numbers a sample is flown with, by name (``commands.*`` and ``x0`` are the nominal's)."""
    cmd, tgt = ctx.commands, ctx.target
    named: dict[str, Any] = {
        "commands.times": cmd.times,
        "commands.quaternions": cmd.quaternions,
        "commands.rates": cmd.rates,
        "x0": ctx.x0,
        "inertia": ctx.inertia,
        "target.omega": tgt.omega,
        "target.momentum": tgt.momentum,
        "target.quaternion": tgt.quaternion,
        "t0": ctx.t0,
        "tf": ctx.tf,
        "orbit_rate": ctx.orbit_rate,
        "h_sat": ctx.h_sat,
        "kp": ctx.kp,
        "kd": ctx.kd,
    }
    for k, upd in enumerate(ctx.updates):  # precomputed guidance gains, flown as stored
        for field in _UPDATE_FIELDS:
            named[f"update{k}.{field}"] = getattr(upd, field)
    return {k: np.array(v, dtype=np.float64, order="C") for k, v in named.items()}


_UPDATE_FIELDS = (
    "time_s", "times", "q_nominal", "w_nominal", "gain", "x_star_c", "h_max", "units",
)  # fmt: skip


def with_context_arrays(ctx: CampaignContext, arrays: dict[str, FloatArray]) -> CampaignContext:
    """``ctx`` flown with the given numbers instead of its own (see :func:`context_arrays`)."""
    a = arrays
    return dataclasses.replace(
        ctx,
        commands=Commands(
            times=a["commands.times"].copy(),
            quaternions=a["commands.quaternions"].copy(),
            rates=a["commands.rates"].copy(),
        ),
        x0=a["x0"].copy(),
        inertia=a["inertia"].copy(),
        target=Target(
            omega=a["target.omega"].copy(),
            momentum=a["target.momentum"].copy(),
            quaternion=a["target.quaternion"].copy(),
        ),
        t0=float(a["t0"]),
        tf=float(a["tf"]),
        orbit_rate=float(a["orbit_rate"]),
        h_sat=float(a["h_sat"]),
        kp=float(a["kp"]),
        kd=float(a["kd"]),
        updates=tuple(_rebuilt_update(a, k, upd) for k, upd in enumerate(ctx.updates)),
    )


def _rebuilt_update(arrays: dict[str, FloatArray], k: int, like: Any) -> Any:
    values = {}
    for field in _UPDATE_FIELDS:
        v = arrays[f"update{k}.{field}"].copy()
        values[field] = float(v) if v.ndim == 0 else v
    return dataclasses.replace(like, **values)


def _sha256(arrays: dict[str, FloatArray]) -> str:
    h = hashlib.sha256()
    for name in sorted(arrays):
        arr = np.array(arrays[name], dtype=np.float64, order="C")
        h.update(f"{name}{arr.shape}".encode())
        h.update(arr.tobytes())
    return h.hexdigest()


def manifest_for(ctx: CampaignContext, samples: int) -> dict[str, Any]:
    """The identity of a campaign: its settings and a fingerprint of its numeric inputs."""
    return {
        "format": STORE_FORMAT,
        "version": STORE_VERSION,
        "scenario": ctx.scenario_name,
        "factor": ctx.factor,
        "seed": int(ctx.seed),
        "ranges": {k: float(v) for k, v in sorted(ctx.ranges.items())},
        "samples": int(samples),
        "step_s": float(ctx.step_s),
        "command_interval_s": command_interval_of(ctx),
        "guidance": ctx.guidance,
        "update_interval_s": ctx.update_interval_s,
        "zpm_version": __version__,
        "context_sha256": _sha256(context_arrays(ctx)),
        "columns": list(COLUMNS),
    }


def _relative_difference(stored: FloatArray, new: FloatArray) -> float:
    if stored.shape != new.shape:
        return math.inf
    scale = float(np.max(np.abs(stored), initial=0.0))
    diff = float(np.max(np.abs(stored - new), initial=0.0))
    if diff == 0.0:
        return 0.0
    return diff / scale if scale > 0.0 else math.inf


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # pragma: no cover - platforms without directory handles
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


def atomic_write(path: Path, write: Any, text: bool = False) -> None:
    """Write ``path`` atomically: ``write(fileobj)`` into a temp file, fsync, replace.

    ``text``: the file object is a UTF-8 text stream (``\n`` line ends), else binary.
    """
    path = Path(path)
    tmp = path.parent / f".{path.name}.{secrets.token_hex(6)}.tmp"
    # os.open with 0o666 honours the umask (mkstemp would force 0o600).
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o666)
    try:
        f: IO[Any]
        if text:
            f = os.fdopen(fd, "w", encoding="utf-8", newline="")
        else:
            f = os.fdopen(fd, "wb")
        with f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    _fsync_dir(path.parent)


class ChunkStore:
    """The ``store/`` directory of one campaign; get one with :meth:`open`.

    ``manifest`` and ``arrays`` (:func:`context_arrays`) are the stored ones
    when resuming, else those of the new campaign.
    """

    def __init__(self, root: Path, manifest: dict[str, Any], arrays: dict[str, FloatArray]) -> None:
        self.root = Path(root)
        self.manifest = manifest
        self.arrays = arrays
        self.samples = int(manifest["samples"])

    # -- opening -------------------------------------------------------------------
    @classmethod
    def open(
        cls, root: str | os.PathLike[str], ctx: CampaignContext, samples: int, resume: bool
    ) -> ChunkStore:
        """Check ``root`` against the campaign ``(ctx, samples)`` without writing anything.

        A missing store is fine (:meth:`create` makes it); an existing one
        needs ``resume`` and a matching campaign, else :class:`CampaignError`.
        """
        path = Path(root)
        manifest = manifest_for(ctx, samples)
        arrays = context_arrays(ctx)
        if not path.exists():
            return cls(path, manifest, arrays)
        if not resume:
            raise CampaignError(
                f"out: {path} already holds a campaign store; pass --resume to continue it "
                "or choose another --out"
            )
        stored = cls._read_manifest(path)
        if stored is None:
            # Killed before the manifest landed: nothing was computed yet.
            if any(_CHUNK_RE.match(p.name) for p in path.iterdir()):
                raise CampaignError(
                    f"resume: {path} has chunk files but no {MANIFEST_NAME}; choose another --out"
                )
            return cls(path, manifest, arrays)
        for key in IDENTITY_KEYS:
            if stored.get(key) != manifest[key]:
                raise CampaignError(
                    f"resume: {key} differs from the stored campaign (store has "
                    f"{stored.get(key)!r}, this run {manifest[key]!r}); rerun with the stored "
                    "settings or choose another --out"
                )
        stored_arrays = cls._read_context(path, stored)
        for name, value in arrays.items():
            old = stored_arrays.get(name)
            rel = math.inf if old is None else _relative_difference(old, value)
            if rel > INPUT_RTOL:
                hint = "; another nominal solution?" if name.startswith(("commands", "x0")) else ""
                raise CampaignError(
                    f"resume: {name} differs from the stored campaign (max relative difference "
                    f"{rel:.2g}{hint}); rerun with the stored settings or choose another --out"
                )
        return cls(path, stored, stored_arrays)

    @staticmethod
    def _read_manifest(path: Path) -> dict[str, Any] | None:
        file = path / MANIFEST_NAME
        try:
            stored = json.loads(file.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return None
        except (OSError, ValueError) as exc:
            raise CampaignError(
                f"resume: cannot read {file} ({exc}); choose another --out"
            ) from None
        if not isinstance(stored, dict):
            raise CampaignError(f"resume: {file} is not a campaign manifest; choose another --out")
        return stored

    @staticmethod
    def _read_context(path: Path, manifest: dict[str, Any]) -> dict[str, FloatArray]:
        file = path / CONTEXT_NAME
        try:
            with np.load(file, allow_pickle=False) as data:
                arrays = {name: np.asarray(data[name], dtype=np.float64) for name in data.files}
        except Exception as exc:  # noqa: BLE001 - any unreadable file is refused the same way
            raise CampaignError(
                f"resume: cannot read {file} ({type(exc).__name__}); choose another --out"
            ) from None
        if _sha256(arrays) != manifest.get("context_sha256"):
            raise CampaignError(
                f"resume: {file} does not match {MANIFEST_NAME} (corrupt?); choose another --out"
            )
        return arrays

    def context(self, ctx: CampaignContext) -> CampaignContext:
        """``ctx`` flown with this store's numbers (the first run's, when resuming)."""
        return with_context_arrays(ctx, self.arrays)

    def create(self) -> None:
        """Make the directory, write ``context.npz`` and the manifest (kept on resume)."""
        self.root.mkdir(parents=True, exist_ok=True)
        if not (self.root / MANIFEST_NAME).exists():
            arrays = self.arrays
            atomic_write(self.root / CONTEXT_NAME, lambda f: np.savez(f, **arrays))  # type: ignore[arg-type]
            text = json.dumps(self.manifest, indent=2) + "\n"
            atomic_write(self.root / MANIFEST_NAME, lambda f: f.write(text), text=True)

    # -- chunks --------------------------------------------------------------------
    def write_chunk(self, start: int, stop: int, columns: dict[str, FloatArray]) -> None:
        """Store samples ``start .. stop-1`` (one array per column, in index order)."""
        n = stop - start
        arrays = {}
        for name in COLUMNS:
            arr = np.ascontiguousarray(np.asarray(columns[name], dtype=np.float64))
            if arr.shape != (n,):
                raise ValueError(f"chunk {start}-{stop}: column {name} has shape {arr.shape}")
            arrays[name] = arr
        if not np.array_equal(arrays["index"], np.arange(start, stop, dtype=np.float64)):
            raise ValueError(f"chunk {start}-{stop}: index column does not match its range")
        atomic_write(self.root / chunk_name(start, stop), lambda f: np.savez(f, **arrays))  # type: ignore[arg-type]

    def read_chunk(self, start: int, stop: int) -> dict[str, FloatArray] | None:
        """The chunk's columns, or ``None`` if its file is missing, partial or corrupt."""
        file = self.root / chunk_name(start, stop)
        n = stop - start
        try:
            with np.load(file, allow_pickle=False) as data:
                if set(data.files) != set(COLUMNS):
                    return None
                cols = {name: np.asarray(data[name]) for name in COLUMNS}
        except Exception:  # noqa: BLE001 - any unreadable file is simply not finished
            return None
        for arr in cols.values():
            if arr.dtype != np.float64 or arr.shape != (n,):
                return None
        if not np.array_equal(cols["index"], np.arange(start, stop, dtype=np.float64)):
            return None
        return cols

    def _listed(self) -> list[tuple[int, int]]:
        if not self.root.is_dir():
            return []
        out = []
        for p in self.root.iterdir():
            m = _CHUNK_RE.match(p.name)
            if m:
                out.append((int(m.group(1)), int(m.group(2))))
        return sorted(out)

    def finished(self) -> tuple[list[tuple[int, int]], int]:
        """Valid finished chunks ``(start, stop)`` sorted by start, and how many were discarded.

        Unreadable chunk files and left-over temporary files are deleted
        (their samples are recomputed).  Overlapping valid chunks cannot come
        from one campaign at a time and raise :class:`CampaignError`.
        """
        good: list[tuple[int, int]] = []
        discarded = 0
        if self.root.is_dir():
            for p in self.root.iterdir():
                if p.name.startswith(".") and p.name.endswith(".tmp"):
                    p.unlink(missing_ok=True)
        for start, stop in self._listed():
            valid = 0 <= start < stop <= self.samples and self.read_chunk(start, stop) is not None
            if not valid:
                (self.root / chunk_name(start, stop)).unlink(missing_ok=True)
                discarded += 1
                continue
            if good and start < good[-1][1]:
                raise CampaignError(
                    f"store: {chunk_name(*good[-1])} and {chunk_name(start, stop)} overlap "
                    f"in {self.root} (two runs wrote it at once?); choose another --out"
                )
            good.append((start, stop))
        return good, discarded

    def iter_chunks(self) -> Iterator[tuple[int, int, dict[str, FloatArray]]]:
        """All chunks in index order, checking that every sample appears exactly once."""
        expected = 0
        for start, stop in self._listed():
            if start != expected:
                what = "missing" if start > expected else "duplicated"
                lo, hi = sorted((start, expected))
                raise CampaignError(
                    f"store: samples {lo}..{hi - 1} are {what} in {self.root}; rerun with --resume"
                )
            cols = self.read_chunk(start, stop)
            if cols is None:
                raise CampaignError(
                    f"store: {chunk_name(start, stop)} is unreadable; rerun with --resume"
                )
            yield start, stop, cols
            expected = stop
        if expected != self.samples:
            raise CampaignError(
                f"store: samples {expected}..{self.samples - 1} are missing in {self.root}; "
                "rerun with --resume"
            )

    def assemble(self) -> dict[str, FloatArray]:
        """Every column of samples ``0 .. samples-1`` in index order, read from the chunk files."""
        cols = {name: np.empty(self.samples, dtype=np.float64) for name in COLUMNS}
        for start, stop, chunk in self.iter_chunks():
            for name in COLUMNS:
                cols[name][start:stop] = chunk[name]
        return cols


def missing_ranges(finished: list[tuple[int, int]], samples: int) -> list[tuple[int, int]]:
    """The gaps ``[start, stop)`` of ``0 .. samples-1`` not covered by sorted ``finished``."""
    gaps = []
    cursor = 0
    for start, stop in finished:
        if start > cursor:
            gaps.append((cursor, start))
        cursor = max(cursor, stop)
    if cursor < samples:
        gaps.append((cursor, samples))
    return gaps
