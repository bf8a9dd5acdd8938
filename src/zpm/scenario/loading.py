"""Scenarios by name or path: the built-ins (package data under ``zpm/scenarios``) and files."""

from __future__ import annotations

import os
import stat
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

from zpm.scenario.checks import ScenarioError, _fail
from zpm.scenario.model import Scenario
from zpm.scenario.toml_io import loads

__all__ = ["MAX_SCENARIO_BYTES", "builtin_names", "builtins", "load"]

_BUILTIN_PACKAGE = "zpm"
_BUILTIN_DIR = "scenarios"


def _builtin_dir() -> Any:
    return resources.files(_BUILTIN_PACKAGE).joinpath(_BUILTIN_DIR)


def builtin_names() -> list[str]:
    """Names of the built-in scenarios, sorted."""
    return sorted(
        entry.name[: -len(".toml")]
        for entry in _builtin_dir().iterdir()
        if entry.name.endswith(".toml") and entry.is_file()
    )


def builtins() -> list[tuple[str, str]]:
    """``(name, one-line description)`` of each built-in scenario."""
    return [(name, _load_builtin(name).description) for name in builtin_names()]


@cache
def _load_builtin(name: str) -> Scenario:
    text = _builtin_dir().joinpath(f"{name}.toml").read_text(encoding="utf-8")
    return loads(text, source=f"builtin:{name}")


def _unknown_name(name: str) -> ScenarioError:
    names = ", ".join(builtin_names())
    return _fail(
        None,
        f"unknown scenario {name!r} (not a built-in name and no such file)",
        f"use a built-in ({names}) or a path to a .toml file",
        None,
    )


#: Largest scenario file read (the built-ins are about 3 kB).
MAX_SCENARIO_BYTES = 1 << 20


def _read_limited(path: Path, source: str) -> bytes:
    """The bytes of a regular file of at most MAX_SCENARIO_BYTES (a device, FIFO or huge
    file is refused at once instead of being read without end).
    """
    # O_NONBLOCK: opening a FIFO must not wait for a writer (no effect on regular files);
    # symlinks are followed, so what a link names is checked.
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    with os.fdopen(fd, "rb") as f:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise _fail(None, "not a regular file", "give a scenario TOML file", source)
        raw = f.read(MAX_SCENARIO_BYTES + 1)
    if len(raw) > MAX_SCENARIO_BYTES:
        raise _fail(
            None,
            f"larger than {MAX_SCENARIO_BYTES // 1024} KiB",
            "give a scenario TOML file (the built-ins are about 3 kB)",
            source,
        )
    return raw


def load(name_or_path: str | os.PathLike[str]) -> Scenario:
    """Load a built-in scenario by name, or a scenario file by path.

    A plain string that is a built-in name wins over a file of that name in
    the working directory (write ``./name`` to force the file).
    """
    if isinstance(name_or_path, str):
        if name_or_path in builtin_names():
            return _load_builtin(name_or_path)
        looks_like_path = (
            os.sep in name_or_path
            or "/" in name_or_path
            or name_or_path.endswith(".toml")
            or Path(name_or_path).exists()
        )
        if not looks_like_path:
            raise _unknown_name(name_or_path)
    path = Path(name_or_path)
    source = str(path)
    try:
        raw = _read_limited(path, source)
    except FileNotFoundError as exc:
        names = ", ".join(builtin_names())
        raise _fail(
            None, "file not found", f"check the path, or use a built-in name ({names})", source
        ) from exc
    except OSError as exc:
        raise _fail(
            None, f"cannot read file ({exc.strerror or exc})", "give a readable .toml file", source
        ) from exc
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise _fail(
            None, "not a UTF-8 text file", "give a scenario TOML file (UTF-8 text)", source
        ) from exc
    return loads(text, source=source)
