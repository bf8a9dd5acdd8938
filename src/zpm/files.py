"""Atomic file output: a file zpm writes is either complete or absent, never half-written.

Every writer goes through a hidden temporary file in the destination directory
(``.<name>.<random>.tmp``), flushed and fsync'ed, then :func:`os.replace`'d
onto its name (atomic on POSIX and Windows for paths on one file system) and
the directory fsync'ed, so an error, an interrupt or a killed process leaves
the previous content (or nothing) in place.  New files honour the umask, as
any file a program creates.  A write that fails (a full disk, ...) raises
:class:`zpm.outputs.WriteError`, naming the file; the temporary file is removed.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import IO, Any

from zpm.outputs import WriteError

__all__ = [
    "atomic_write",
    "atomic_write_bytes",
    "atomic_write_json",
    "atomic_write_text",
    "dumps_json",
    "existing",
]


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


def atomic_write(
    path: str | os.PathLike[str], write: Callable[[IO[Any]], object], text: bool = False
) -> Path:
    r"""Write ``path`` atomically: ``write(fileobj)`` into a temporary file, fsync, replace.

    ``text``: the file object is a UTF-8 text stream (``\n`` line ends), else binary.
    The directory must exist.  An :class:`OSError` (a full disk, ...) becomes
    :class:`zpm.outputs.WriteError`, ``cannot write PATH: CAUSE``; returns the path.
    """
    target = Path(path)
    tmp = target.parent / f".{target.name}.{secrets.token_hex(6)}.tmp"
    try:
        # os.open with 0o666 honours the umask (mkstemp would force 0o600)
        flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
        fd = os.open(tmp, flags, 0o666)
    except OSError as err:
        raise WriteError(target, err) from err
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
        os.replace(tmp, target)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError) and not isinstance(exc, WriteError):
            # ENOSPC and the like name no file: say which one could not be written
            raise WriteError(target, exc) from exc
        raise
    _fsync_dir(target.parent)
    return target


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically, creating parent directories; returns the path."""
    target = Path(path)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise WriteError(target, err) from err
    return atomic_write(target, lambda f: f.write(data))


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
