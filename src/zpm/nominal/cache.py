r"""Cross-process cache of the NLP build of :mod:`zpm.nominal.transcription`: its CasADi functions.

Every new process (a command, a test worker, a campaign worker) builds the
NLP's functions before its first solve.  This module keeps the built functions
on disk, one file per problem structure, and the next process loads them
instead: measured in CPU time on a loaded 2-core machine, 20 ms against a
22–25 ms build for 12A.1 and 39–44 ms against 41–53 ms for 13A.1's ten-segment
mesh; storing costs 15–35 ms once (docs/nominal.md, "Building the NLP").

* **Where.**  ``$ZPM_CACHE_DIR/nlp`` when ``ZPM_CACHE_DIR`` is set, else the
  platform's user cache directory: ``$XDG_CACHE_HOME/zpm/nlp`` (default
  ``~/.cache/zpm/nlp``) on Linux, ``~/Library/Caches/zpm/nlp`` on macOS,
  ``%LOCALAPPDATA%\zpm\Cache\nlp`` on Windows.  ``ZPM_CACHE_DIR=off`` turns the
  cache off (everything is built in memory, as without it).
* **Keyed by structure.**  The caller describes what it built from (a JSON-able
  mapping: for a transcription its mesh, the serialized model functions, the
  bounds and the hash of the code that builds it); this module adds what makes
  any build stale (its own file format, the zpm, CasADi and numpy versions, the
  machine)
  and names the file by the SHA-256 of the whole.  A changed problem has another
  name, so a stale build is never found.
* **Never wrong, never fatal.**  Each file is one JSON header line (the key, the
  description, the payload's length and SHA-256) followed by CasADi's own
  serialization of the functions (graphs of operations and constants, no Python,
  no pickle).  A file whose header, length or hash does not match, or that CasADi
  cannot read, is not loaded; the caller also checks the loaded functions'
  shapes.  Either refusal logs one warning line (the entry, why, and that it is
  rebuilt with nothing lost) and the rebuilt functions replace the file.
  Writes go to a temporary file renamed into place (``os.replace``), so
  concurrent processes building the same entry each write a complete file and a
  reader never sees a partial one.  A directory that
  cannot be written leaves the build in memory, with one warning line per
  directory and process.
* **Bounded.**  Entries larger than :data:`MAX_ENTRY_BYTES` (which load no faster
  than they build) are not written; after a write, the least recently used
  entries are removed while the directory holds more than :data:`MAX_BYTES`.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import platform
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from zpm._version import __version__
from zpm.files import atomic_write_bytes

#: Environment variable naming zpm's cache root (the NLP builds go in its ``nlp``
#: directory); the value ``off`` turns the cache off.
ENV_DIR = "ZPM_CACHE_DIR"
#: Values of :data:`ENV_DIR` that turn the cache off.
OFF_VALUES = frozenset({"off", "0", "no", "false", "none"})
#: Bump when what a file holds, or how it is laid out, changes.
FORMAT = 1
#: The directory is pruned (least recently used first) back to 3/4 of this.
MAX_BYTES = 256 * 2**20
#: Larger entries are not written: beyond this size reading one takes as long as building it.
#: Measured: docs/experiments/2026-12-22-tuned-constants.md#max_entry_bytes.
MAX_ENTRY_BYTES = 4 * 2**20
#: Suffix of the cache entries.
SUFFIX = ".casadi"
#: Temporary files older than this (s) are a killed writer's and are removed.
_STALE_TMP_S = 3600.0
_MAGIC = "zpm-casadi-cache"

_log = logging.getLogger(__name__)
_warned: set[str] = set()


def directory() -> Path | None:
    """The NLP cache directory, from the environment at the time of the call; ``None`` if off."""
    value = os.environ.get(ENV_DIR, "").strip()
    if value.lower() in OFF_VALUES:
        return None
    root = Path(value).expanduser() if value else _user_cache_root()
    return root / "nlp"


def _user_cache_root() -> Path:
    """The zpm directory in the platform's user cache (XDG on Linux and other Unixes)."""
    home = Path.home()
    if sys.platform == "darwin":
        return home / "Library" / "Caches" / "zpm"
    if os.name == "nt":
        local = os.environ.get("LOCALAPPDATA")
        return (Path(local) if local else home / "AppData" / "Local") / "zpm" / "Cache"
    xdg = os.environ.get("XDG_CACHE_HOME", "")
    # the XDG spec: a relative path is invalid and is ignored
    base = Path(xdg) if xdg and Path(xdg).is_absolute() else home / ".cache"
    return base / "zpm"


def environment() -> dict[str, Any]:
    """What makes every cached build stale when it changes."""
    return {
        "format": FORMAT,
        "zpm": __version__,
        "casadi": ca.CasadiMeta.version(),
        # the LGL nodes, weights and differentiation matrices are numpy's (baked in as constants)
        "numpy": np.__version__,
        "machine": platform.machine(),
    }


def key(description: Mapping[str, Any]) -> str:
    """SHA-256 (hex) naming the entry of ``description`` in this environment."""
    full = {"environment": environment(), "description": description}
    text = json.dumps(full, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def entry_path(description: Mapping[str, Any]) -> Path | None:
    """The file that holds (or would hold) the build of ``description``; ``None`` if off."""
    where = directory()
    return None if where is None else where / f"{key(description)}{SUFFIX}"


def load(description: Mapping[str, Any]) -> list[ca.Function] | None:
    """The functions stored for ``description``, or ``None`` (off, absent, or unusable).

    An entry that is present but unusable (unreadable, a header, length or hash that
    does not match, a payload CasADi cannot read) is reported by one log line
    (:func:`report_unusable`); the caller then builds and stores anew.
    """
    path = entry_path(description)
    if path is None:
        return None
    try:
        data = path.read_bytes()
    except (FileNotFoundError, NotADirectoryError):  # absent: nothing to report
        return None
    except OSError as err:
        report_unusable(path, f"cannot be read ({err.strerror or err})")
        return None
    functions, reason = _decode(data, path.stem)
    if functions is None:
        report_unusable(path, reason)
        return None
    try:
        os.utime(path)  # its use, for the least-recently-used pruning
    except OSError:
        pass
    return functions


def report_unusable(path: Path, reason: str) -> None:
    """One log line (warning level): the entry at ``path`` is not used, and is rebuilt.

    Nothing is lost: an entry only saves build time, and the rebuilt functions
    replace the file.
    """
    _log.warning(
        "zpm: NLP cache entry %s is unusable (%s); rebuilding it, nothing is lost",
        path.name,
        reason,
    )


def _decode(data: bytes, expected_key: str) -> tuple[list[ca.Function] | None, str]:
    """The functions of one entry's bytes and ``""``, or ``None`` and why not."""
    head, sep, payload = data.partition(b"\n")
    if not sep:
        return None, "no header line"
    try:
        header = json.loads(head)
    except ValueError:
        return None, "header is not JSON"
    if not isinstance(header, dict) or header.get("magic") != _MAGIC:
        return None, "not a zpm cache file"
    checks = (
        ("format", FORMAT, "another cache format"),
        ("key", expected_key, "header names another key"),
        ("size", len(payload), "truncated or extended payload"),
        ("sha256", hashlib.sha256(payload).hexdigest(), "payload hash mismatch"),
    )
    for field, expected, reason in checks:
        if header.get(field) != expected:
            return None, reason
    try:
        functions = ca.StringDeserializer(payload.decode("ascii")).unpack()
    except (UnicodeDecodeError, RuntimeError):
        return None, "CasADi cannot read the payload"
    if not isinstance(functions, list) or not all(isinstance(f, ca.Function) for f in functions):
        return None, "payload is not a list of CasADi functions"
    return functions, ""


def store(description: Mapping[str, Any], functions: Sequence[ca.Function]) -> Path | None:
    """Write ``functions`` as the entry of ``description``; its path, or ``None`` if not written.

    Not written when the cache is off or the entry would exceed
    :data:`MAX_ENTRY_BYTES`.  An unwritable directory is reported once (a warning
    line) and otherwise ignored.
    """
    path = entry_path(description)
    if path is None:
        return None
    serializer = ca.StringSerializer()
    serializer.pack(list(functions))
    payload = serializer.encode().encode("ascii")
    if len(payload) > MAX_ENTRY_BYTES:
        return None
    header = {
        "magic": _MAGIC,
        "format": FORMAT,
        "key": path.stem,
        "size": len(payload),
        "sha256": hashlib.sha256(payload).hexdigest(),
        "environment": environment(),
        "description": description,
    }
    data = json.dumps(header, sort_keys=True, allow_nan=False).encode() + b"\n" + payload
    try:
        atomic_write_bytes(path, data)  # zpm's one writer: a temporary file renamed into place
    except OSError as err:  # zpm.outputs.WriteError, an OSError naming the file
        if path.is_file():  # another process wrote it meanwhile (e.g. Windows refuses the rename)
            return path
        _warn_once(path.parent, err)
        return None
    prune(path.parent)
    return path


def _warn_once(where: Path, err: OSError) -> None:
    if str(where) in _warned:
        return
    _warned.add(str(where))
    cause = err.__cause__ if isinstance(err.__cause__, OSError) else err
    _log.warning(
        "zpm: cannot write the NLP cache in %s (%s); building in memory "
        "(set %s to a writable directory, or to 'off')",
        where,
        cause.strerror or cause,
        ENV_DIR,
    )


def prune(where: Path, max_bytes: int = MAX_BYTES) -> None:
    """Remove the least recently used entries until ``where`` holds at most 3/4 of ``max_bytes``.

    Only runs when the directory holds more than ``max_bytes``; also removes
    temporary files a killed writer left behind.  Errors (a file another process
    removed first, a read-only directory) are ignored.
    """
    now = time.time()
    entries: list[tuple[float, int, Path]] = []
    try:
        listing = list(where.iterdir())
    except OSError:
        return
    for item in listing:
        try:
            stat = item.stat()
            if item.suffix == ".tmp" and now - stat.st_mtime > _STALE_TMP_S:
                item.unlink()
            elif item.suffix == SUFFIX:
                entries.append((stat.st_mtime, stat.st_size, item))
        except OSError:
            continue
    total = sum(size for _, size, _ in entries)
    if total <= max_bytes:
        return
    for _, size, item in sorted(entries):
        if total <= 0.75 * max_bytes:
            break
        try:
            item.unlink()
            total -= size
        except OSError:
            continue
