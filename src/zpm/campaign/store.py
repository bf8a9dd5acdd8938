"""Append-only on-disk store of a campaign's finished chunks (docs/method.md §8).

Layout, under ``out_dir/store/`` (store version 2)::

    context.npz                          the campaign's numeric inputs (see below)
    updates.npz                          guided campaigns only: the numbers of the updates
    manifest.json                        identity of the campaign (written before any chunk)
    chunk-<start:09d>-<stop:09d>.npz     one per finished chunk: samples start..stop-1

A chunk file holds one ``(stop - start,)`` float64 array per column of
:data:`zpm.campaign.evaluate.COLUMNS`.  Every file is written atomically: to
a hidden temporary file in the same directory (``.<name>.<random>.tmp``,
which never matches the chunk pattern), flushed and fsync'ed, then
``os.replace``'d onto its name and the directory fsync'ed.  A process killed
at any point therefore leaves either a complete chunk or none; a file that
still fails to load (a truncated copy, a disk error) is treated as not
finished, deleted and recomputed.  A write that fails (a full disk) raises
:class:`zpm.outputs.WriteError` naming the file.

**A store holds data, never code.**  Anyone who can write ``out_dir`` can rewrite
every file here, the manifest and its SHA-256 fingerprints included, so nothing read
back may be able to run code: there is no pickle.  Every ``.npz`` is read by
:func:`load_arrays`, which takes exactly the expected array names and checks each
array's dtype and shape from its header before reading its data, and refuses object
arrays (``allow_pickle=False``); JSON is parsed as JSON.  The fingerprints in the
manifest catch corruption, not tampering: what bounds tampering is that every number
read is compared with the number zpm rebuilds itself (below), so a tamperer can move a
number at most by the rebuild tolerance.

The manifest records the campaign's settings — store version, scenario name, factor,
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

Guidance updates (``CampaignContext.updates``: whatever objects the guidance mode flies,
e.g. precomputed NOC/MPC command gains, or bound-aware updates with their corrector's
grids) are rebuilt on resume by zpm's own code, as they were made the first time; only
their numbers come from the store, for the same bit-identity (a rebuilt gain differs in
its last ~1e-11, see :data:`UPDATE_RTOL`).  :func:`flatten_updates` walks the objects
(tuples, lists, dicts, dataclass fields, other objects' pickling state) into a *layout*
(each part's name, type, dtype and shape; flags, integers and text by value) and named
arrays (every float and numeric array: ``update3.gain``, ...), which ``updates.npz``
holds (the layout as a JSON text array, ``layout``).  A resume compares the stored
layout with the rebuilt one exactly, reads the arrays the rebuilt layout names (each of
its dtype and shape), compares the numbers (:func:`first_difference`: floats to
:data:`UPDATE_RTOL`, integers exactly) and flies copies of the rebuilt objects holding
the stored numbers (:func:`substitute_updates`); nothing else is read from the file.  Any
mismatch is a one-line :class:`CampaignError` naming the file and the array, or the part
that differs.  A version-1 store (pickled ``updates.pkl``, from zpm before this format),
or a store holding any file that is not one of the above, is refused on resume without
reading anything; a version-1 store can still be replaced.

Every chunk file also holds ``campaign``, the SHA-256 of its campaign's
manifest (:attr:`ChunkStore.identity`): a chunk written by another campaign
(same index range, other settings) is not this campaign's and is recomputed.
"""

from __future__ import annotations

import contextlib
import copyreg
import dataclasses
import hashlib
import json
import math
import os
import re
import shutil
import tempfile
import zipfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.lib import format as npy_format

from zpm import errors
from zpm._version import __version__
from zpm.campaign.evaluate import COLUMNS, CampaignContext
from zpm.campaign.perturbations import CampaignError
from zpm.control import Commands
from zpm.files import atomic_write
from zpm.plant.loop import Target
from zpm.types import FloatArray

STORE_FORMAT = "zpm-campaign-store"
#: Version 2: the guidance updates are data (``updates.npz``), no longer a pickle.
STORE_VERSION = 2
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
UPDATES_NAME = "updates.npz"
#: Where version 1 stores (zpm before the data-only updates) pickled their updates: never
#: read; a store holding it is refused on resume, and may be replaced.
LEGACY_UPDATES_NAME = "updates.pkl"
#: Name of the updates' layout (JSON text) inside :data:`UPDATES_NAME`.
LAYOUT_ARRAY = "layout"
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


# ---------------------------------------------------------------------------
# data-only files: .npz read without unpickling, every array's name, dtype and shape
# checked before its data is read


class StoreFileError(errors.ZpmError, ValueError):
    """What is wrong with one store file, in one line (internal: the store turns it into a
    :class:`CampaignError` naming the file)."""


#: What :func:`load_arrays` expects of one array: its dtype (or, as a one-letter
#: string, its dtype kind: ``"U"`` for text of any length) and its shape.
ArraySpec = tuple["np.dtype[Any] | str", tuple[int, ...]]
#: Longest text array :func:`load_arrays` reads (characters): the updates' layout
#: is a few hundred kB at most.
MAX_TEXT = 1 << 24


def _dtype_matches(found: np.dtype[Any], wanted: np.dtype[Any] | str) -> bool:
    if isinstance(wanted, str):
        return found.kind == wanted and (found.kind != "U" or found.itemsize <= 4 * MAX_TEXT)
    return found == wanted


def _read_member(zf: zipfile.ZipFile, name: str, wanted: ArraySpec) -> np.ndarray:
    dtype, shape = wanted
    with zf.open(f"{name}.npy") as fp:
        # the header first: nothing is allocated, nothing unpickled, for a wrong array
        version = npy_format.read_magic(fp)
        if version == (1, 0):
            found_shape, fortran, found = npy_format.read_array_header_1_0(fp)
        elif version == (2, 0):
            found_shape, fortran, found = npy_format.read_array_header_2_0(fp)
        else:
            raise StoreFileError(f"array {name!r} has an unknown format version {version}")
        if found.hasobject:
            raise StoreFileError(f"array {name!r} holds Python objects, not numbers")
        if not _dtype_matches(found, dtype):
            raise StoreFileError(f"array {name!r} is {found}, expected {dtype}")
        if tuple(found_shape) != tuple(shape):
            raise StoreFileError(f"array {name!r} has shape {found_shape}, expected {tuple(shape)}")
        # then its bytes, as numpy's own reader takes them for an array without objects
        # (read_array would parse the header a second time: 30 % of a chunk's read)
        size = math.prod(found_shape) * found.itemsize
        data = fp.read(size)
    if len(data) != size:
        raise StoreFileError(f"array {name!r} is truncated")
    flat = np.frombuffer(data, dtype=found)
    return flat.reshape(found_shape, order="F" if fortran else "C").copy(order="K")


def load_arrays(file: Path, expected: dict[str, ArraySpec]) -> dict[str, np.ndarray]:
    """The arrays of the ``.npz`` ``file``: exactly the names of ``expected``, each of its dtype
    and shape, checked from the array's header before its data is read.

    Nothing is ever unpickled (object arrays are refused from their header).  Raises
    :class:`StoreFileError` naming the first array that is missing, unexpected or wrong.
    """
    try:
        with zipfile.ZipFile(file) as zf:
            members = zf.namelist()
            names = [m[: -len(".npy")] for m in members if m.endswith(".npy")]
            if len(names) != len(members) or len(set(names)) != len(names):
                odd = sorted(set(members) - {f"{n}.npy" for n in names}) or members
                raise StoreFileError(f"holds {odd[0]!r}, which is not one NumPy array")
            extra = [n for n in names if n not in expected]
            if extra:
                raise StoreFileError(f"holds an array {extra[0]!r} this campaign does not have")
            missing = [n for n in expected if n not in set(names)]
            if missing:
                raise StoreFileError(f"has no array {missing[0]!r}")
            return {name: _read_member(zf, name, spec) for name, spec in expected.items()}
    except StoreFileError:
        raise
    except Exception as exc:  # noqa: BLE001 - a damaged zip or header: one line, no traceback
        raise StoreFileError(f"cannot be read ({type(exc).__name__})") from None


# ---------------------------------------------------------------------------
# guidance updates as data: a layout (types, structure, flags) and named arrays
#
# The updates are rebuilt on resume by the code that made them; only their numbers are
# read from the store.  A walk of the update objects names every part: tuples, lists and
# dicts, dataclasses by their compared fields (``compare=False`` fields are measurements
# or derived: the dataclass's constructor derives them again), other objects by their
# pickling state (instance dict and slots, as ``copy`` would take it).  Floats and numeric
# arrays are stored; None, bools, ints and strings are compared from the layout only.


class NotDataError(errors.ZpmError, TypeError):
    """An update holds something that is not numbers, flags, text or plain containers
    (internal: a guidance mode whose updates a store cannot hold is a zpm defect)."""


@dataclasses.dataclass(frozen=True)
class StoredUpdates:
    """Guidance updates as data: ``layout`` (JSON-able ``[name, kind, detail]`` entries in
    walk order) and ``arrays`` (every float and numeric array, by the same names)."""

    layout: list[list[Any]]
    arrays: dict[str, np.ndarray]

    def digest(self) -> str:
        """SHA-256 of the layout and every array's name, dtype, shape and bytes."""
        h = hashlib.sha256(_layout_text(self.layout).encode("utf-8"))
        for name, arr in self.arrays.items():
            h.update(f"\0{name}\0{arr.dtype.str}\0{arr.shape}\0".encode())
            h.update(np.ascontiguousarray(arr).tobytes())
        return h.hexdigest()

    def specs(self) -> dict[str, ArraySpec]:
        """What each stored array must be: its dtype and shape."""
        return {name: (arr.dtype, arr.shape) for name, arr in self.arrays.items()}


def _layout_text(layout: list[list[Any]]) -> str:
    # one entry per line: a diff of two layouts reads line by line
    return "[\n" + ",\n".join(json.dumps(e, allow_nan=False) for e in layout) + "\n]\n"


_NUMERIC_KINDS = "biuf"
_KEY_TYPES = (type(None), bool, int, float, str)
#: Values that are never "shared" in a layout: equal ones may or may not be one object
#: (interning, caches), and their sharing changes no number (arrays are only read).
_VALUES = (*_KEY_TYPES, np.generic, np.ndarray, tuple)


def _child_name(name: str, key: object) -> str:
    if name == "updates":  # the updates tuple: update0, update1, ...
        return f"update{key}"
    return f"{name}[{key!r}]"


def _parts(obj: Any, name: str) -> tuple[str, Any, list[tuple[str, Any]]]:
    """``(kind, detail, children)`` of one node of an update graph (see above)."""
    if obj is None:
        return "none", None, []
    if isinstance(obj, bool | str):
        return type(obj).__name__, obj, []
    if isinstance(obj, np.generic):
        if obj.dtype.kind not in _NUMERIC_KINDS:
            raise NotDataError(f"{name}: a {type(obj).__name__} is not data a store holds")
        return "scalar", obj.dtype.str, []
    if isinstance(obj, int):
        return "int", int(obj), []
    if isinstance(obj, float):
        return "float", "<f8", []
    if isinstance(obj, np.ndarray):
        if type(obj) is not np.ndarray or obj.dtype.kind not in _NUMERIC_KINDS:
            raise NotDataError(f"{name}: a {type(obj).__name__} of {obj.dtype} is not numbers")
        return "array", [obj.dtype.str, list(obj.shape)], []
    if type(obj) in (tuple, list):
        kids = [(_child_name(name, k), x) for k, x in enumerate(obj)]
        return type(obj).__name__, len(obj), kids
    if type(obj) is dict:
        bad = [k for k in obj if not isinstance(k, _KEY_TYPES)]
        if bad:
            raise NotDataError(f"{name}: a dict key {bad[0]!r} is not a number or text")
        return "dict", len(obj), [(f"{name}[{k!r}]", v) for k, v in obj.items()]
    kind = f"{type(obj).__module__}.{type(obj).__qualname__}"
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        fields = [f.name for f in dataclasses.fields(obj) if f.compare]
        return "object", kind, [(f"{name}.{f}", getattr(obj, f)) for f in fields]
    state = _pickling_state(obj, name)
    return "object", kind, [(f"{name}.{k}", v) for k, v in _state_items(state)]


def _pickling_state(obj: Any, name: str) -> Any:
    """The state ``copy`` would take of a plain object (``__reduce_ex__``), else NotDataError."""
    try:
        rv = obj.__reduce_ex__(4)
    except Exception as exc:  # noqa: BLE001 - e.g. an extension type
        raise NotDataError(f"{name}: a {type(obj).__name__} has no state ({exc})") from None
    plain = (
        isinstance(rv, tuple)
        and len(rv) >= 2
        and rv[0] is copyreg.__newobj__  # type: ignore[attr-defined]
        and rv[1] == (type(obj),)
        and all(x is None for x in rv[3:])
    )
    state = rv[2] if plain and len(rv) > 2 else None
    if not plain or not (state is None or isinstance(state, dict) or _is_slot_state(state)):
        raise NotDataError(f"{name}: a {type(obj).__name__} is not plain data")
    return state


def _is_slot_state(state: Any) -> bool:
    return (
        isinstance(state, tuple)
        and len(state) == 2
        and all(part is None or type(part) is dict for part in state)
    )


def _state_items(state: Any) -> list[tuple[str, Any]]:
    parts = state if _is_slot_state(state) else (state,)
    items: list[tuple[str, Any]] = []
    for part in parts:
        if part:
            bad = [k for k in part if not isinstance(k, str)]
            if bad:
                raise NotDataError(f"attribute name {bad[0]!r} is not text")
            items.extend(part.items())
    return items


def flatten_updates(updates: Sequence[Any]) -> StoredUpdates:
    """Guidance updates as :class:`StoredUpdates` (raises :class:`NotDataError` for parts
    that are not data: functions, foreign objects, object arrays, ...)."""
    layout: list[list[Any]] = []
    arrays: dict[str, np.ndarray] = {}
    seen: dict[int, tuple[str, Any]] = {}  # id -> (first name, the object, kept alive)

    def walk(obj: Any, name: str) -> None:
        # Sharing of objects is part of the layout (one corrector for every update): a
        # shared object is walked (and stored) once.  Values are walked where they occur.
        shareable = not isinstance(obj, _VALUES)
        if shareable and id(obj) in seen:
            layout.append([name, "same", seen[id(obj)][0]])
            return
        if shareable:
            seen[id(obj)] = (name, obj)
        kind, detail, kids = _parts(obj, name)
        layout.append([name, kind, detail])
        if kind in ("float", "scalar", "array"):
            if name in arrays:
                raise NotDataError(f"{name}: two parts of the updates have this name")
            arrays[name] = np.array(obj, dtype=np.float64 if kind == "float" else obj.dtype)
        for child, value in kids:
            walk(value, child)

    walk(tuple(updates), "updates")
    names = [e[0] for e in layout]
    if len(set(names)) != len(names):
        raise NotDataError("two parts of the updates have the same name")
    return StoredUpdates(layout, arrays)


def _array_difference(stored: np.ndarray, new: np.ndarray) -> float:
    """Max |difference| / max |stored| (floats; non-finite entries must be equal), 0 or inf
    for integers and flags (exact)."""
    if stored.shape != new.shape or stored.dtype != new.dtype:
        return math.inf
    if stored.dtype.kind != "f":
        return 0.0 if np.array_equal(stored, new) else math.inf
    a, b = stored.astype(np.float64), new.astype(np.float64)
    finite = np.isfinite(a)
    if not np.array_equal(finite, np.isfinite(b)) or not np.array_equal(
        a[~finite], b[~finite], equal_nan=True
    ):
        return math.inf
    return _relative_difference(a[finite], b[finite])


def _layout_difference(stored: list[list[Any]], rebuilt: list[list[Any]]) -> str | None:
    """The name of the first entry in which two layouts differ, or ``None``."""
    for old, new in zip(stored, rebuilt, strict=False):
        if old != new:
            return str(new[0])
    if len(stored) != len(rebuilt):
        longer = stored if len(stored) > len(rebuilt) else rebuilt
        return str(longer[min(len(stored), len(rebuilt))][0])
    return None


def first_difference(stored: StoredUpdates, rebuilt: StoredUpdates) -> tuple[str, float] | None:
    """The first part of ``rebuilt`` that differs from ``stored``: ``(name, difference)``.

    The layouts (types, structure, flags, text, integers) must be equal; floats and float
    arrays may differ by :data:`UPDATE_RTOL` relative (max |difference| / max |stored
    value|, per array), integer and flag arrays not at all.  ``None`` when all match.
    """
    differs = _layout_difference(stored.layout, rebuilt.layout)
    if differs is not None:
        return differs, math.inf
    for name, new_arr in rebuilt.arrays.items():
        rel = _array_difference(stored.arrays[name], new_arr)
        if not rel <= UPDATE_RTOL:
            return name, rel
    return None


def compare_updates(stored: Any, rebuilt: Any) -> tuple[str, float] | None:
    """The first part of the updates ``rebuilt`` that differs from ``stored`` (see
    :func:`first_difference`): ``(name, difference)``, or ``None``."""
    return first_difference(flatten_updates(stored), flatten_updates(rebuilt))


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def substitute_updates(rebuilt: Sequence[Any], arrays: dict[str, np.ndarray]) -> tuple[Any, ...]:
    """``rebuilt`` with the stored numbers ``arrays`` (named as :func:`flatten_updates` names
    them, e.g. after :func:`first_difference` accepted them) in place of its own.

    Copies: no rebuilt object is changed.  Only parts that hold a different number are
    copied (the rest is shared with ``rebuilt``); a dataclass is copied through its
    constructor (:func:`dataclasses.replace`), so that fields it derives (``compare=False``)
    are derived from the stored numbers, other objects through their pickling state.
    """
    memo: dict[int, Any] = {}

    def sub(obj: Any, name: str) -> Any:
        shareable = not isinstance(obj, _VALUES)
        if shareable and id(obj) in memo:
            return memo[id(obj)]
        kind, _, kids = _parts(obj, name)
        if kind in ("float", "scalar", "array"):
            stored = arrays[name]
            new: Any = obj
            if not _same_bits(stored, np.asarray(obj)):
                if kind == "float":
                    new = float(stored)
                elif kind == "scalar":
                    new = stored[()]
                else:
                    new = stored.copy()
                    if not obj.flags.writeable:
                        new.setflags(write=False)
        else:
            values = [sub(value, child) for child, value in kids]
            changed = any(v is not value for v, (_, value) in zip(values, kids, strict=True))
            new = _rebuilt(obj, kind, values) if changed else obj
        if shareable:
            memo[id(obj)] = new
        return new

    return tuple(sub(tuple(rebuilt), "updates"))


def _rebuilt(obj: Any, kind: str, values: list[Any]) -> Any:
    """A copy of ``obj`` with its parts (in :func:`_parts` order) replaced by ``values``."""
    if kind in ("tuple", "list"):
        return type(obj)(values)
    if kind == "dict":
        return dict(zip(obj.keys(), values, strict=True))
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        fields = [f for f in dataclasses.fields(obj) if f.compare]
        by_name = dict(zip((f.name for f in fields), values, strict=True))
        new = dataclasses.replace(obj, **{f.name: by_name[f.name] for f in fields if f.init})
        for f in fields:
            if not f.init:  # e.g. a matrix the constructor builds: the stored one is flown
                object.__setattr__(new, f.name, by_name[f.name])
        return new
    state = _pickling_state(obj, type(obj).__name__)
    parts = list(state) if _is_slot_state(state) else [state]
    it = iter(values)
    parts = [None if part is None else {k: next(it) for k in part} for part in parts]
    new_state: Any = tuple(parts) if _is_slot_state(state) else parts[0]
    new = copyreg.__newobj__(type(obj))  # type: ignore[attr-defined]
    if hasattr(new, "__setstate__"):
        new.__setstate__(new_state)
        return new
    dict_part, slot_part = new_state if _is_slot_state(state) else (new_state, None)
    if dict_part:
        new.__dict__.update(dict_part)
    for key, value in (slot_part or {}).items():
        object.__setattr__(new, key, value)
    return new


def _sha256(arrays: dict[str, FloatArray]) -> str:
    h = hashlib.sha256()
    for name in sorted(arrays):
        arr = np.array(arrays[name], dtype=np.float64, order="C")
        h.update(f"{name}{arr.shape}".encode())
        h.update(arr.tobytes())
    return h.hexdigest()


def manifest_for(
    ctx: CampaignContext, samples: int, updates: StoredUpdates | None = None
) -> dict[str, Any]:
    """The identity of a campaign: its settings and a fingerprint of its numeric inputs.

    ``updates`` are the guidance updates as data (:func:`flatten_updates`), if any.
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
        "updates_sha256": None if updates is None else updates.digest(),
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
        stored_updates: StoredUpdates | None = None,
    ) -> None:
        self.root = Path(root)
        self.manifest = manifest
        self.arrays = arrays
        self.updates = updates
        self._stored_updates = stored_updates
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
        flat = flatten_updates(ctx.updates) if ctx.updates else None
        manifest = manifest_for(ctx, samples, flat)
        arrays = context_arrays(ctx)
        fresh = cls(path, manifest, arrays, tuple(ctx.updates), flat)
        if not path.exists():
            return fresh
        if not resume:
            raise CampaignError(
                f"out: {path} already holds a campaign store", reason=errors.STORE_EXISTS
            )
        cls._check_entries(path)
        stored = cls._read_manifest(path)
        if stored is None:
            # Killed before the manifest landed: nothing was computed yet.
            if any(_CHUNK_RE.match(p.name) for p in path.iterdir()):
                raise CampaignError(
                    f"resume: {path} has chunk files but no {MANIFEST_NAME}",
                    reason=errors.ANOTHER_OUT,
                )
            return fresh
        cls._check_format(path, stored)
        for key in IDENTITY_KEYS:
            if stored.get(key) != manifest[key]:
                raise CampaignError(
                    f"resume: {key} differs from the stored campaign (store has "
                    f"{stored.get(key)!r}, this run {manifest[key]!r}); rerun with the stored "
                    "settings",
                    reason=errors.SETTINGS_DIFFER,
                )
        stored_arrays = cls._read_context(path, stored, arrays)
        for name, value in arrays.items():
            rel = _relative_difference(stored_arrays[name], value)
            if not rel <= INPUT_RTOL:
                hint = "; another nominal solution?" if name.startswith(("commands", "x0")) else ""
                raise CampaignError(
                    f"resume: {name} differs from the stored campaign (max relative difference "
                    f"{rel:.2g}{hint}); rerun with the stored settings",
                    reason=errors.SETTINGS_DIFFER,
                )
        stored_flat = cls._read_updates(path, stored, flat)
        if stored_flat is None or flat is None:
            return cls(path, stored, stored_arrays)
        found = first_difference(stored_flat, flat)
        if found is not None:
            name, rel = found
            raise CampaignError(
                f"resume: {name} differs from the stored campaign (max relative difference "
                f"{rel:.2g}); rerun with the stored settings",
                reason=errors.SETTINGS_DIFFER,
            )
        try:
            updates = substitute_updates(ctx.updates, stored_flat.arrays)
        except Exception as exc:  # noqa: BLE001 - e.g. a constructor refusing a stored number
            raise CampaignError(
                f"resume: {path / UPDATES_NAME}: the updates cannot be rebuilt with the stored "
                f"numbers ({type(exc).__name__}: {' '.join(str(exc).split())})",
                reason=errors.ANOTHER_OUT,
            ) from None
        return cls(path, stored, stored_arrays, updates, stored_flat)

    @staticmethod
    def _check_entries(path: Path) -> None:
        """A resumed store holds only this zpm's store files (an older store is refused)."""
        if path.is_symlink() or not path.is_dir():
            raise CampaignError(
                f"resume: {path} is not a campaign store directory", reason=errors.ANOTHER_OUT
            )
        names = sorted(p.name for p in path.iterdir())
        if LEGACY_UPDATES_NAME in names:
            raise CampaignError(
                f"resume: {path} is the store of an older zpm (its guidance updates are in "
                f"{LEGACY_UPDATES_NAME}, which this zpm never reads) and cannot be resumed; "
                "start the campaign again",
                reason=errors.EXISTS,
            )
        foreign = [n for n in names if not is_store_entry(n)]
        if foreign:
            raise CampaignError(
                f"resume: {path} holds {foreign[0]!r}, which is not a file of this zpm's "
                "campaign store",
                reason=errors.FOREIGN_STORE,
            )

    @staticmethod
    def _check_format(path: Path, stored: dict[str, Any]) -> None:
        if stored.get("format") != STORE_FORMAT:
            raise CampaignError(
                f"resume: {path / MANIFEST_NAME} is not a campaign manifest",
                reason=errors.ANOTHER_OUT,
            )
        version = stored.get("version")
        if type(version) is not int or version != STORE_VERSION:
            age = "a newer" if type(version) is int and version > STORE_VERSION else "an older"
            raise CampaignError(
                f"resume: {path} is the store of {age} zpm (store version {version!r}; this "
                f"zpm reads version {STORE_VERSION}) and cannot be resumed; start the "
                "campaign again",
                reason=errors.EXISTS,
            )

    @staticmethod
    def _read_manifest(path: Path) -> dict[str, Any] | None:
        file = path / MANIFEST_NAME
        try:
            stored = json.loads(file.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return None
        except (OSError, ValueError, RecursionError) as exc:
            raise CampaignError(
                f"resume: cannot read {file} ({type(exc).__name__})", reason=errors.ANOTHER_OUT
            ) from None
        if not isinstance(stored, dict):
            raise CampaignError(
                f"resume: {file} is not a campaign manifest", reason=errors.ANOTHER_OUT
            )
        return stored

    @staticmethod
    def _load(file: Path, expected: dict[str, ArraySpec]) -> dict[str, np.ndarray]:
        try:
            return load_arrays(file, expected)
        except StoreFileError as err:
            raise CampaignError(f"resume: {file} {err}", reason=errors.ANOTHER_OUT) from None

    @classmethod
    def _read_context(
        cls, path: Path, manifest: dict[str, Any], rebuilt: dict[str, FloatArray]
    ) -> dict[str, FloatArray]:
        """The stored context: the names of ``rebuilt``, float64, of their shapes."""
        file = path / CONTEXT_NAME
        expected: dict[str, ArraySpec] = {
            name: (np.dtype(np.float64), arr.shape) for name, arr in rebuilt.items()
        }
        arrays = cls._load(file, expected)
        if _sha256(arrays) != manifest.get("context_sha256"):
            raise CampaignError(
                f"resume: {file} does not match {MANIFEST_NAME} (corrupt?)",
                reason=errors.ANOTHER_OUT,
            )
        return arrays

    @classmethod
    def _read_updates(
        cls, path: Path, manifest: dict[str, Any], rebuilt: StoredUpdates | None
    ) -> StoredUpdates | None:
        """The stored guidance updates as data, or ``None`` for a campaign without.

        The layout is read first and must list the rebuilt updates' own arrays; each array
        is then read only if its name, dtype and shape are the rebuilt one's.
        """
        digest = manifest.get("updates_sha256")
        file = path / UPDATES_NAME
        if digest is None or rebuilt is None:
            if digest is not None or rebuilt is not None:  # guidance is an identity key
                raise CampaignError(
                    f"resume: {path} does not hold this campaign's guidance updates",
                    reason=errors.ANOTHER_OUT,
                )
            return None
        text = cls._load_layout(file)
        try:
            layout = json.loads(text)
        except (ValueError, RecursionError) as exc:
            raise CampaignError(
                f"resume: {file} array {LAYOUT_ARRAY!r} is not JSON ({type(exc).__name__})",
                reason=errors.ANOTHER_OUT,
            ) from None
        ok = isinstance(layout, list) and all(
            isinstance(e, list) and len(e) == 3 and all(isinstance(x, str) for x in e[:2])
            for e in layout
        )
        if not ok:
            raise CampaignError(
                f"resume: {file} array {LAYOUT_ARRAY!r} is not a layout of guidance updates",
                reason=errors.ANOTHER_OUT,
            )
        differs = _layout_difference(layout, rebuilt.layout)
        if differs is not None:
            raise CampaignError(
                f"resume: {differs} differs from the stored campaign (its type, structure "
                "or flags); rerun with the stored settings",
                reason=errors.SETTINGS_DIFFER,
            )
        arrays = cls._load(file, {LAYOUT_ARRAY: ("U", ()), **rebuilt.specs()})
        del arrays[LAYOUT_ARRAY]
        stored_flat = StoredUpdates(layout, arrays)
        if stored_flat.digest() != digest:
            raise CampaignError(
                f"resume: {file} does not match {MANIFEST_NAME} (corrupt?)",
                reason=errors.ANOTHER_OUT,
            )
        return stored_flat

    @staticmethod
    def _load_layout(file: Path) -> str:
        """The layout text of ``file`` (its other arrays are read once the layout matches)."""
        try:
            with zipfile.ZipFile(file) as zf:
                if f"{LAYOUT_ARRAY}.npy" not in zf.namelist():
                    raise StoreFileError(f"has no array {LAYOUT_ARRAY!r}")
                arr = _read_member(zf, LAYOUT_ARRAY, ("U", ()))
        except StoreFileError as err:
            raise CampaignError(f"resume: {file} {err}", reason=errors.ANOTHER_OUT) from None
        except Exception as exc:  # noqa: BLE001 - a damaged zip: one line, no traceback
            raise CampaignError(
                f"resume: {file} cannot be read ({type(exc).__name__})", reason=errors.ANOTHER_OUT
            ) from None
        return str(arr[()])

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
            atomic_write(
                self.root / CONTEXT_NAME, lambda f: np.savez(f, allow_pickle=False, **arrays)
            )
            flat = self._stored_updates
            if flat is not None:
                named = {LAYOUT_ARRAY: np.array(_layout_text(flat.layout)), **flat.arrays}
                atomic_write(
                    self.root / UPDATES_NAME, lambda f: np.savez(f, allow_pickle=False, **named)
                )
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
        atomic_write(
            self.root / chunk_name(start, stop), lambda f: np.savez(f, allow_pickle=False, **named)
        )

    def read_chunk(self, start: int, stop: int) -> dict[str, FloatArray] | None:
        """The chunk's columns, or ``None`` if its file is missing, partial, corrupt or foreign.

        Foreign: written by another campaign (its identity is not :attr:`identity`).
        """
        file = self.root / chunk_name(start, stop)
        n = stop - start
        expected: dict[str, ArraySpec] = {name: (np.dtype(np.float64), (n,)) for name in COLUMNS}
        expected[CHUNK_IDENTITY] = ("U", ())
        try:
            data = load_arrays(file, expected)
        except StoreFileError:  # any unreadable file is simply not finished
            return None
        if str(data.pop(CHUNK_IDENTITY)[()]) != self.identity:
            return None
        if not np.array_equal(data["index"], np.arange(start, stop, dtype=np.float64)):
            return None
        return data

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
    """Whether ``name`` is a file a campaign store writes (chunks, manifest, scratch files).

    The pickled updates of an older zpm's store (:data:`LEGACY_UPDATES_NAME`) count: such a
    store may be replaced (it is never resumed, :meth:`ChunkStore.open`).
    """
    return (
        name in (MANIFEST_NAME, CONTEXT_NAME, UPDATES_NAME, LEGACY_UPDATES_NAME)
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
