"""Atomic file output: a result file is either complete or absent, never half-written.

Every writer goes through a temporary file in the destination directory and
:func:`os.replace` (atomic on POSIX and Windows for paths on one file
system), so an error or an interrupt part-way leaves the previous content
(or nothing) in place.  A write that fails (a full disk, ...) raises
:class:`zpm.outputs.WriteError`, naming the file.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from zpm.outputs import WriteError

__all__ = [
    "atomic_write_bytes",
    "atomic_write_json",
    "atomic_write_text",
    "dumps_json",
    "existing",
]

_FILE_MODE = 0o644  # mkstemp creates 0600; results are ordinary readable files


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (creating parent directories); returns the path.

    An :class:`OSError` (a full disk, ...) becomes :class:`zpm.outputs.WriteError`,
    ``cannot write PATH: CAUSE``; the temporary file is removed.
    """
    target = Path(path)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    except OSError as err:
        raise WriteError(target, err) from err
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, _FILE_MODE)
        os.replace(tmp, target)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError):  # ENOSPC and the like name no file: say which one
            raise WriteError(target, exc) from exc
        raise
    return target


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def _json_value(value: Any) -> str:
    if isinstance(value, list) and value and all(isinstance(row, list) for row in value):
        rows = ",\n  ".join(json.dumps(row, allow_nan=False) for row in value)
        return f"[\n  {rows}\n ]"
    return json.dumps(value, allow_nan=False)


def dumps_json(data: Any) -> str:
    """JSON text, strict (no NaN or infinity), one line per top-level key and per table row.

    Compact enough for long histories, yet ``head`` shows the summary keys.
    """
    if not isinstance(data, dict) or not data:
        return json.dumps(data, allow_nan=False) + "\n"
    items = [f" {json.dumps(str(k))}: {_json_value(v)}" for k, v in data.items()]
    return "{\n" + ",\n".join(items) + "\n}\n"


def atomic_write_json(path: str | os.PathLike[str], data: Any) -> Path:
    """Write ``data`` as JSON (:func:`dumps_json`) to ``path`` atomically."""
    return atomic_write_text(path, dumps_json(data))


def existing(paths: Iterable[str | os.PathLike[str]]) -> list[Path]:
    """The entries of ``paths`` that already exist (files or anything else)."""
    return [Path(p) for p in paths if os.path.lexists(p)]
