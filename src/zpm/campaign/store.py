"""Append-only on-disk store of a campaign's finished chunks (docs/method.md §8).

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

Guidance updates (``CampaignContext.updates``: whatever objects the guidance
mode flies, e.g. precomputed NOC/MPC command gains) are stored as the first
run made them, pickled in ``updates.pkl`` (its SHA-256 is in the manifest).
A resume rebuilds them, compares the rebuilt objects with the stored ones
field by field (:func:`compare_updates`, numbers to :data:`UPDATE_RTOL`,
everything else exactly) and flies the stored objects.

Every chunk file also holds ``campaign``, the SHA-256 of its campaign's
manifest (:attr:`ChunkStore.identity`): a chunk written by another campaign
(same index range, other settings) is not this campaign's and is recomputed.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import math
import os
import pickle
import re
import secrets
import shutil
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np

from zpm import __version__, errors
from zpm.campaign.evaluate import COLUMNS, CampaignContext
from zpm.campaign.perturbations import CampaignError
from zpm.control import Commands
from zpm.simulate import Target
from zpm.types import FloatArray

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
UPDATES_NAME = "updates.pkl"
#: How closely rebuilt guidance updates must match the stored ones (same
#: measure, per array).  A gain is the solution of the correction's linear
#: two-point boundary-value system, whose conditioning amplifies the ulp-level
#: differences of a re-solved nominal: measured up to 2.7e-11 between two
#: processes on 12A.1 (largest at the last update, where the remaining horizon
#: is shortest).  Another nominal, scenario or weighting changes them by orders
#: of magnitude more than this bound, which keeps a wide margin over rounding.
UPDATE_RTOL = 1e-6
#: Array name of the campaign identity inside every chunk file.
CHUNK_IDENTITY = "campaign"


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
    return {k: np.array(v, dtype=np.float64, order="C") for k, v in named.items()}


def with_context_arrays(
    ctx: CampaignContext, arrays: dict[str, FloatArray], updates: tuple[Any, ...] | None = None
) -> CampaignContext:
    """``ctx`` flown with the given numbers (and guidance ``updates``) instead of its own."""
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
        updates=ctx.updates if updates is None else tuple(updates),
    )


def pickle_updates(updates: tuple[Any, ...]) -> bytes | None:
    """The bytes of ``updates.pkl`` (``None`` without updates: open loop, reopt)."""
    if not updates:
        return None
    return pickle.dumps(tuple(updates), protocol=pickle.HIGHEST_PROTOCOL)


def _update_fields(obj: Any) -> dict[str, Any] | None:
    """The data of an update object: its compared dataclass fields, else its pickled state
    (``__getstate__``: the instance dict and any slots), else ``None``."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj) if f.compare}
    getstate = getattr(obj, "__getstate__", None)
    try:
        state = getstate() if callable(getstate) else getattr(obj, "__dict__", None)
    except Exception:  # noqa: BLE001 - e.g. an extension type: compared with == instead
        return None
    if isinstance(state, tuple) and len(state) == 2:  # (instance dict or None, slots dict)
        merged: dict[str, Any] = {}
        for part in state:
            if isinstance(part, dict):
                merged.update(part)
        return merged
    return dict(state) if isinstance(state, dict) else None


def compare_updates(stored: Any, rebuilt: Any, name: str = "updates") -> tuple[str, float] | None:
    """The first part of ``rebuilt`` that differs from ``stored``: ``(name, difference)``.

    Walks tuples, lists, dicts and the fields of update objects (dataclass
    fields, else ``__dict__``).  Numbers and numeric arrays may differ by
    :data:`UPDATE_RTOL` relative (max |difference| / max |stored value|);
    anything else (types, shapes, strings, flags) must be equal.  ``None``
    when everything matches.
    """
    if isinstance(stored, bool | str | bytes | type(None)) or isinstance(
        rebuilt, bool | str | bytes | type(None)
    ):
        return None if type(stored) is type(rebuilt) and stored == rebuilt else (name, math.inf)
    if isinstance(stored, int | float | np.number | np.ndarray):
        if not isinstance(rebuilt, int | float | np.number | np.ndarray):
            return name, math.inf
        a, b = np.asarray(stored), np.asarray(rebuilt)
        if a.dtype.kind not in "biuf" or b.dtype.kind not in "biuf":
            return None if a.shape == b.shape and np.array_equal(a, b) else (name, math.inf)
        rel = _relative_difference(a.astype(np.float64), b.astype(np.float64))
        nan_same = np.array_equal(np.isnan(a.astype(float)), np.isnan(b.astype(float)))
        if not nan_same:
            rel = math.inf
        return None if rel <= UPDATE_RTOL else (name, rel)
    if type(stored) is not type(rebuilt):
        return name, math.inf
    if isinstance(stored, list | tuple):
        if len(stored) != len(rebuilt):
            return name, math.inf
        for k, (x, y) in enumerate(zip(stored, rebuilt, strict=True)):
            found = compare_updates(x, y, f"update{k}" if name == "updates" else f"{name}[{k}]")
            if found is not None:
                return found
        return None
    if isinstance(stored, dict):
        if stored.keys() != rebuilt.keys():
            return name, math.inf
        for key in stored:
            found = compare_updates(stored[key], rebuilt[key], f"{name}[{key!r}]")
            if found is not None:
                return found
        return None
    fields_a, fields_b = _update_fields(stored), _update_fields(rebuilt)
    if fields_a is None or fields_b is None:
        return None if stored == rebuilt else (name, math.inf)
    if fields_a.keys() != fields_b.keys():
        return name, math.inf
    for key in fields_a:
        found = compare_updates(fields_a[key], fields_b[key], f"{name}.{key}")
        if found is not None:
            return found
    return None


def _sha256(arrays: dict[str, FloatArray]) -> str:
    h = hashlib.sha256()
    for name in sorted(arrays):
        arr = np.array(arrays[name], dtype=np.float64, order="C")
        h.update(f"{name}{arr.shape}".encode())
        h.update(arr.tobytes())
    return h.hexdigest()


def manifest_for(
    ctx: CampaignContext, samples: int, updates: bytes | None = None
) -> dict[str, Any]:
    """The identity of a campaign: its settings and a fingerprint of its numeric inputs.

    ``updates`` are the pickled guidance updates (:func:`pickle_updates`).
    """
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
        "updates_sha256": None if updates is None else hashlib.sha256(updates).hexdigest(),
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

    ``manifest``, ``arrays`` (:func:`context_arrays`) and ``updates`` (the
    guidance updates) are the stored ones when resuming, else those of the
    new campaign.
    """

    def __init__(
        self,
        root: Path,
        manifest: dict[str, Any],
        arrays: dict[str, FloatArray],
        updates: tuple[Any, ...] = (),
        updates_bytes: bytes | None = None,
    ) -> None:
        self.root = Path(root)
        self.manifest = manifest
        self.arrays = arrays
        self.updates = updates
        self._updates_bytes = updates_bytes
        self.samples = int(manifest["samples"])
        self.identity = hashlib.sha256(
            json.dumps(manifest, sort_keys=True).encode("utf-8")
        ).hexdigest()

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
        updates_bytes = pickle_updates(ctx.updates)
        manifest = manifest_for(ctx, samples, updates_bytes)
        arrays = context_arrays(ctx)
        fresh = cls(path, manifest, arrays, tuple(ctx.updates), updates_bytes)
        if not path.exists():
            return fresh
        if not resume:
            raise CampaignError(
                f"out: {path} already holds a campaign store", reason=errors.STORE_EXISTS
            )
        stored = cls._read_manifest(path)
        if stored is None:
            # Killed before the manifest landed: nothing was computed yet.
            if any(_CHUNK_RE.match(p.name) for p in path.iterdir()):
                raise CampaignError(
                    f"resume: {path} has chunk files but no {MANIFEST_NAME}",
                    reason=errors.ANOTHER_OUT,
                )
            return fresh
        for key in IDENTITY_KEYS:
            if stored.get(key) != manifest[key]:
                raise CampaignError(
                    f"resume: {key} differs from the stored campaign (store has "
                    f"{stored.get(key)!r}, this run {manifest[key]!r}); rerun with the stored "
                    "settings",
                    reason=errors.SETTINGS_DIFFER,
                )
        stored_arrays = cls._read_context(path, stored)
        for name, value in arrays.items():
            old = stored_arrays.get(name)
            rel = math.inf if old is None else _relative_difference(old, value)
            if rel > INPUT_RTOL:
                hint = "; another nominal solution?" if name.startswith(("commands", "x0")) else ""
                raise CampaignError(
                    f"resume: {name} differs from the stored campaign (max relative difference "
                    f"{rel:.2g}{hint}); rerun with the stored settings",
                    reason=errors.SETTINGS_DIFFER,
                )
        stored_bytes, stored_updates = cls._read_updates(path, stored, bool(ctx.updates))
        found = compare_updates(stored_updates, tuple(ctx.updates))
        if found is not None:
            name, rel = found
            raise CampaignError(
                f"resume: {name} differs from the stored campaign (max relative difference "
                f"{rel:.2g}); rerun with the stored settings",
                reason=errors.SETTINGS_DIFFER,
            )
        return cls(path, stored, stored_arrays, stored_updates, stored_bytes)

    @staticmethod
    def _read_manifest(path: Path) -> dict[str, Any] | None:
        file = path / MANIFEST_NAME
        try:
            stored = json.loads(file.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return None
        except (OSError, ValueError) as exc:
            raise CampaignError(
                f"resume: cannot read {file} ({exc})", reason=errors.ANOTHER_OUT
            ) from None
        if not isinstance(stored, dict):
            raise CampaignError(
                f"resume: {file} is not a campaign manifest", reason=errors.ANOTHER_OUT
            )
        return stored

    @staticmethod
    def _read_context(path: Path, manifest: dict[str, Any]) -> dict[str, FloatArray]:
        file = path / CONTEXT_NAME
        try:
            with np.load(file, allow_pickle=False) as data:
                arrays = {name: np.asarray(data[name], dtype=np.float64) for name in data.files}
        except Exception as exc:  # noqa: BLE001 - any unreadable file is refused the same way
            raise CampaignError(
                f"resume: cannot read {file} ({type(exc).__name__})", reason=errors.ANOTHER_OUT
            ) from None
        if _sha256(arrays) != manifest.get("context_sha256"):
            raise CampaignError(
                f"resume: {file} does not match {MANIFEST_NAME} (corrupt?)",
                reason=errors.ANOTHER_OUT,
            )
        return arrays

    @staticmethod
    def _read_updates(
        path: Path, manifest: dict[str, Any], wanted: bool
    ) -> tuple[bytes | None, tuple[Any, ...]]:
        """The stored guidance updates (checked against the manifest's SHA-256 before loading)."""
        digest = manifest.get("updates_sha256")
        file = path / UPDATES_NAME
        if digest is None:
            if wanted:
                raise CampaignError(
                    f"resume: {path} holds no guidance updates ({UPDATES_NAME}; a store of an "
                    "older zpm?)",
                    reason=errors.ANOTHER_OUT,
                )
            return None, ()
        try:
            data = file.read_bytes()
        except OSError as exc:
            raise CampaignError(
                f"resume: cannot read {file} ({type(exc).__name__})", reason=errors.ANOTHER_OUT
            ) from None
        if hashlib.sha256(data).hexdigest() != digest:
            raise CampaignError(
                f"resume: {file} does not match {MANIFEST_NAME} (corrupt?)",
                reason=errors.ANOTHER_OUT,
            )
        # The store is this campaign's own output, written by zpm and checked against
        # its manifest above; it is trusted as the code that reads it.
        updates = pickle.loads(data)  # noqa: S301
        if not isinstance(updates, tuple):
            raise CampaignError(
                f"resume: {file} holds no guidance updates", reason=errors.ANOTHER_OUT
            )
        return data, updates

    def context(self, ctx: CampaignContext) -> CampaignContext:
        """``ctx`` flown with this store's numbers and updates (the first run's, when resuming)."""
        return with_context_arrays(ctx, self.arrays, self.updates)

    def create(self) -> None:
        """Make the directory, write the context, the updates and the manifest (kept on resume).

        The manifest goes last: a store with a manifest has all its inputs.
        """
        self.root.mkdir(parents=True, exist_ok=True)
        if not (self.root / MANIFEST_NAME).exists():
            arrays = self.arrays
            atomic_write(self.root / CONTEXT_NAME, lambda f: np.savez(f, **arrays))  # type: ignore[arg-type]
            data = self._updates_bytes
            if data is not None:
                atomic_write(self.root / UPDATES_NAME, lambda f: f.write(data))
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
        named: dict[str, Any] = {**arrays, CHUNK_IDENTITY: np.array(self.identity)}
        atomic_write(self.root / chunk_name(start, stop), lambda f: np.savez(f, **named))

    def read_chunk(self, start: int, stop: int) -> dict[str, FloatArray] | None:
        """The chunk's columns, or ``None`` if its file is missing, partial, corrupt or foreign.

        Foreign: written by another campaign (its identity is not :attr:`identity`).
        """
        file = self.root / chunk_name(start, stop)
        n = stop - start
        try:
            with np.load(file, allow_pickle=False) as data:
                if set(data.files) != {*COLUMNS, CHUNK_IDENTITY}:
                    return None
                if str(data[CHUNK_IDENTITY]) != self.identity:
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

        Unreadable or foreign chunk files and left-over temporary files are deleted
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
                    f"in {self.root} (two runs wrote it at once?)",
                    reason=errors.ANOTHER_OUT,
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
                    f"store: samples {lo}..{hi - 1} are {what} in {self.root}",
                    reason=errors.RESUME,
                )
            cols = self.read_chunk(start, stop)
            if cols is None:
                raise CampaignError(
                    f"store: {chunk_name(start, stop)} is unreadable", reason=errors.RESUME
                )
            yield start, stop, cols
            expected = stop
        if expected != self.samples:
            raise CampaignError(
                f"store: samples {expected}..{self.samples - 1} are missing in {self.root}",
                reason=errors.RESUME,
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


def check_sample_count(samples: object, name: str = "samples") -> None:
    """A sample count must be an integer from 1 to :data:`MAX_SAMPLES` (CampaignError
    naming ``name``)."""
    is_int = isinstance(samples, int | np.integer) and not isinstance(samples, bool | np.bool_)
    if not is_int or not 1 <= int(samples) <= MAX_SAMPLES:  # type: ignore[call-overload]
        raise CampaignError(
            f"{name}: must be an integer from 1 to {MAX_SAMPLES:,}, got {samples!r}"
        )


# ---------------------------------------------------------------------------
# ownership: what a replacing run may delete, and how it keeps the old results until then

#: Prefix of the directory a replacing run moves the previous outputs into (see :func:`replacing`).
REPLACED_PREFIX = ".zpm-replaced-"


def is_store_entry(name: str) -> bool:
    """Whether ``name`` is a file a campaign store writes (chunks, manifest, scratch files)."""
    return (
        name in (MANIFEST_NAME, CONTEXT_NAME, UPDATES_NAME)
        or _CHUNK_RE.match(name) is not None
        or (name.startswith(".") and name.endswith(".tmp"))
    )


def check_store_is_ours(store: str | os.PathLike[str]) -> None:
    """Refuse (:class:`CampaignError`) to delete ``store`` unless it is a campaign store
    directory with nothing else inside (reason ``errors.FOREIGN_STORE`` for foreign files)."""
    store = Path(store)
    if store.is_symlink() or not store.is_dir():
        raise CampaignError(f"{store} is not a campaign store directory; remove it yourself")
    foreign = sorted(p.name for p in store.iterdir() if not is_store_entry(p.name))
    if foreign:
        raise CampaignError(
            f"{store} holds files that are not a campaign store's (e.g. {foreign[0]!r})",
            reason=errors.FOREIGN_STORE,
        )


def recover_replaced(out_dir: str | os.PathLike[str]) -> None:
    """Finish what a killed replacing run left: its ``.zpm-replaced-*`` directory.

    As :func:`replacing` does on failure: the previous outputs are put back when that run
    wrote no store of its own, and the directory is removed.  Call it under the output
    lock (:func:`zpm.locking.output_lock`).
    """
    out = Path(out_dir)
    if not out.is_dir():
        return
    for aside in sorted(out.glob(f"{REPLACED_PREFIX}*")):
        if aside.is_symlink() or not aside.is_dir():
            continue
        if not os.path.lexists(out / "store"):
            for p in aside.iterdir():
                if not os.path.lexists(out / p.name):
                    os.replace(p, out / p.name)
        shutil.rmtree(aside, ignore_errors=True)


@contextlib.contextmanager
def replacing(
    out_dir: str | os.PathLike[str], outputs: Sequence[Path], replace: bool
) -> Iterator[None]:
    """With ``replace``, move the previous campaign ``outputs`` of ``out_dir`` aside for a run.

    ``outputs`` are the campaign's result paths in ``out_dir`` (its ``store`` among them;
    :func:`zpm.report.campaign_paths`).  They are deleted once the new campaign has
    written its store, and put back if the run fails before that (e.g. an unreachable
    scheduler): a replacing run never loses the old results to a run that computed
    nothing.  A ``store`` that is not a campaign store (:func:`check_store_is_ours`) is
    refused before anything moves.
    """
    out = Path(out_dir)
    recover_replaced(out)
    old = [p for p in outputs if os.path.lexists(p)] if replace else []
    if not old:
        yield
        return
    store = out / "store"
    if store in old:
        check_store_is_ours(store)
    aside = Path(tempfile.mkdtemp(prefix=REPLACED_PREFIX, dir=out))
    for p in old:
        os.replace(p, aside / p.name)
    try:
        yield
    except BaseException:
        if not os.path.lexists(store):  # the new run wrote nothing to keep: restore
            for p in old:
                if not os.path.lexists(p):
                    os.replace(aside / p.name, p)
        shutil.rmtree(aside, ignore_errors=True)
        raise
    shutil.rmtree(aside, ignore_errors=True)
