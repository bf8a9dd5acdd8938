"""What makes a campaign store this campaign's: its manifest, its numbers, its updates as data.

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
"""

from __future__ import annotations

import copyreg
import dataclasses
import hashlib
import json
import math
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.lib import format as npy_format

from zpm import errors
from zpm._version import __version__
from zpm.campaign.evaluate import COLUMNS, CampaignContext
from zpm.control import Commands
from zpm.plant.loop import Target
from zpm.types import FloatArray

STORE_FORMAT = "zpm-campaign-store"
#: Version 2: the guidance updates are data (``updates.npz``), no longer a pickle.
STORE_VERSION = 2
MANIFEST_NAME = "manifest.json"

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
    "sensors",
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
#: Match of rebuilt guidance updates to stored ones: far above rounding, far below any real change.
#: Measured: docs/experiments/2026-12-22-tuned-constants.md#update_rtol.
UPDATE_RTOL = 1e-6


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
    :class:`CampaignError` naming the file).
    """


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


def read_member(zf: zipfile.ZipFile, name: str, wanted: ArraySpec) -> np.ndarray:
    """Array ``name`` of a store file, checked against ``wanted`` before it is read."""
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
            return {name: read_member(zf, name, spec) for name, spec in expected.items()}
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
    (internal: a guidance mode whose updates a store cannot hold is a zpm defect).
    """


@dataclasses.dataclass(frozen=True)
class StoredUpdates:
    """Guidance updates as data: ``layout`` (JSON-able ``[name, kind, detail]`` entries in
    walk order) and ``arrays`` (every float and numeric array, by the same names).
    """

    layout: list[list[Any]]
    arrays: dict[str, np.ndarray]

    def digest(self) -> str:
        """SHA-256 of the layout and every array's name, dtype, shape and bytes."""
        h = hashlib.sha256(layout_text(self.layout).encode("utf-8"))
        for name, arr in self.arrays.items():
            h.update(f"\0{name}\0{arr.dtype.str}\0{arr.shape}\0".encode())
            h.update(np.ascontiguousarray(arr).tobytes())
        return h.hexdigest()

    def specs(self) -> dict[str, ArraySpec]:
        """What each stored array must be: its dtype and shape."""
        return {name: (arr.dtype, arr.shape) for name, arr in self.arrays.items()}


def layout_text(layout: list[list[Any]]) -> str:
    """``layout`` as JSON text, one entry per line."""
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
    that are not data: functions, foreign objects, object arrays, ...).
    """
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
    for integers and flags (exact).
    """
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
    return relative_difference(a[finite], b[finite])


def layout_difference(stored: list[list[Any]], rebuilt: list[list[Any]]) -> str | None:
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
    differs = layout_difference(stored.layout, rebuilt.layout)
    if differs is not None:
        return differs, math.inf
    for name, new_arr in rebuilt.arrays.items():
        rel = _array_difference(stored.arrays[name], new_arr)
        if not rel <= UPDATE_RTOL:
            return name, rel
    return None


def compare_updates(stored: Any, rebuilt: Any) -> tuple[str, float] | None:
    """The first part of the updates ``rebuilt`` that differs from ``stored`` (see
    :func:`first_difference`): ``(name, difference)``, or ``None``.
    """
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


def context_sha256(arrays: dict[str, FloatArray]) -> str:
    """SHA-256 hex digest of a campaign context's ``arrays`` (names, shapes, float64 values)."""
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
        "sensors": None if ctx.sensors is None else ctx.sensors.as_dict(),
        "zpm_version": __version__,
        "context_sha256": context_sha256(context_arrays(ctx)),
        "updates_sha256": None if updates is None else updates.digest(),
        "columns": list(COLUMNS),
    }


def relative_difference(stored: FloatArray, new: FloatArray) -> float:
    """Max |difference| / max |stored|; 0 if equal, inf for other shapes or a zero ``stored``."""
    if stored.shape != new.shape:
        return math.inf
    scale = float(np.max(np.abs(stored), initial=0.0))
    diff = float(np.max(np.abs(stored - new), initial=0.0))
    if diff == 0.0:
        return 0.0
    return diff / scale if scale > 0.0 else math.inf
