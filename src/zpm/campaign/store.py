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

Every chunk file also holds ``campaign``, the SHA-256 of its campaign's
manifest (:attr:`ChunkStore.identity`): a chunk written by another campaign
(same index range, other settings) is not this campaign's and is recomputed.

What identifies a campaign (the manifest, the context and the guidance updates as data)
is :mod:`zpm.campaign.identity`; replacing a previous campaign's outputs is
:mod:`zpm.campaign.replacement`.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from zpm import errors
from zpm.campaign.evaluate import COLUMNS, CampaignContext
from zpm.campaign.identity import (
    CONTEXT_NAME,
    IDENTITY_KEYS,
    INPUT_RTOL,
    LAYOUT_ARRAY,
    LEGACY_UPDATES_NAME,
    MANIFEST_NAME,
    STORE_FORMAT,
    STORE_VERSION,
    UPDATES_NAME,
    ArraySpec,
    StoredUpdates,
    StoreFileError,
    context_arrays,
    context_sha256,
    first_difference,
    flatten_updates,
    layout_difference,
    layout_text,
    load_arrays,
    manifest_for,
    read_member,
    relative_difference,
    substitute_updates,
    with_context_arrays,
)
from zpm.campaign.perturbations import CampaignError
from zpm.files import atomic_write
from zpm.types import FloatArray

_CHUNK_RE = re.compile(r"^chunk-(\d{9})-(\d{9})\.npz$")
#: Array name of the campaign identity inside every chunk file.
CHUNK_IDENTITY = "campaign"


def chunk_name(start: int, stop: int) -> str:
    """File name of the chunk holding samples ``start .. stop-1``."""
    return f"chunk-{start:09d}-{stop:09d}.npz"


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
            rel = relative_difference(stored_arrays[name], value)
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
        if context_sha256(arrays) != manifest.get("context_sha256"):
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
        differs = layout_difference(layout, rebuilt.layout)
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
                arr = read_member(zf, LAYOUT_ARRAY, ("U", ()))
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
                named = {LAYOUT_ARRAY: np.array(layout_text(flat.layout)), **flat.arrays}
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
