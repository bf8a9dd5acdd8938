"""Library errors say what is wrong; only the command line names its flags.

Every message a module below :mod:`zpm.cli` raises is checked, as source: no string
in a ``raise`` names a command-line flag (``--force``, ``--out``, ...) or a ``zpm``
command.  Each reason the library gives (zpm.errors) has the command line's advice.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

import zpm
from zpm import errors
from zpm.campaign.perturbations import CampaignError
from zpm.cli.common import ADVICE, advised
from zpm.outputs import OutputError, output_dir, refuse_existing

SRC = Path(zpm.__file__).parent
FLAG = re.compile(r"(?<![\w-])--[a-z][a-z-]*|'zpm [a-z]+|`zpm [a-z]+")


def _is_error_call(node: ast.AST) -> bool:
    """A call of an exception class by its name: ``FooError(...)``, ``SolveFailure(...)``."""
    if not isinstance(node, ast.Call):
        return False
    func = node.func
    name = func.id if isinstance(func, ast.Name) else getattr(func, "attr", "")
    return name.endswith(("Error", "Failure", "Exception"))


def _raised_strings(tree: ast.AST) -> list[tuple[int, str]]:
    """(line, text) of every string literal (f-string parts included) inside a raise or an
    exception's construction."""
    found = []
    for node in ast.walk(tree):
        exc = node.exc if isinstance(node, ast.Raise) else node if _is_error_call(node) else None
        if exc is not None:
            for inner in ast.walk(exc):
                if isinstance(inner, ast.Constant) and isinstance(inner.value, str):
                    found.append((inner.lineno, inner.value))
    return found


def _library_files() -> list[Path]:
    return sorted(p for p in SRC.rglob("*.py") if "cli" not in p.relative_to(SRC).parts)


def test_the_scan_finds_a_flag_in_a_raise() -> None:
    for source in (
        'raise ValueError(f"x = {x}; pass --force to overwrite")',
        "raise ValueError(\"no nominal; run 'zpm solve' first\")",
        'err = ExecutorError("lost it; rerun with --resume")',
    ):
        assert any(FLAG.search(t) for _, t in _raised_strings(ast.parse(source))), source
    assert not any(FLAG.search(t) for _, t in _raised_strings(ast.parse('raise E("a-b --")')))


def test_no_library_error_names_a_command_line_flag() -> None:
    files = _library_files()
    assert len(files) > 40 and SRC / "campaign" / "store.py" in files
    offenders = [
        f"{path.relative_to(SRC)}:{line}: {text!r}"
        for path in files
        for line, text in _raised_strings(ast.parse(path.read_text(encoding="utf-8")))
        if FLAG.search(text)
    ]
    assert offenders == []


def test_every_reason_has_the_command_lines_advice() -> None:
    reasons = {getattr(errors, name) for name in errors.__all__ if name.isupper()}
    assert reasons == set(ADVICE)


def test_advised_appends_the_flag_advice_of_the_reason() -> None:
    err = CampaignError("out: x already holds a campaign store", reason=errors.STORE_EXISTS)
    assert advised(err) == (
        "out: x already holds a campaign store; pass --resume to continue it or choose "
        "another --out"
    )
    assert advised(CampaignError("samples: bad")) == "samples: bad"
    assert advised(ValueError("plain")) == "plain"


def test_output_dir_refuses_existing_results_with_a_reason(tmp_path: Path) -> None:
    (tmp_path / "a.json").write_text("{}")
    (tmp_path / "b.png").write_text("")
    planned = [tmp_path / "a.json", tmp_path / "b.png", tmp_path / "c.csv"]
    with pytest.raises(OutputError, match=r"a\.json already exists \(and 1 more") as err:
        refuse_existing(planned, replace=False)
    assert err.value.reason == errors.EXISTS
    refuse_existing(planned, replace=True)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with (
        pytest.raises(OutputError, match="is not a directory") as err,
        output_dir(blocker, [], False),
    ):
        pass
    assert err.value.reason == errors.ANOTHER_OUT
    fresh = tmp_path / "fresh"
    with pytest.raises(OutputError), output_dir(fresh, [tmp_path / "a.json"], False):
        pass
    assert not fresh.exists()  # created by the refused run, and removed again


# ---------------------------------------------------------------------------
# one base class


def _error_classes() -> list[tuple[str, str]]:
    """(module, class name) of every exception class defined below :mod:`zpm.cli`: a
    class whose bases name an error (``...Error``, ``...Failure``, ``Exception``)."""
    found = []
    for path in _library_files():
        module = ".".join(("zpm", *path.relative_to(SRC).with_suffix("").parts))
        module = module.removesuffix(".__init__")
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ClassDef) and any(
                (getattr(b, "id", None) or getattr(b, "attr", "")).endswith(
                    ("Error", "Failure", "Exception")
                )
                for b in node.bases
            ):
                found.append((module, node.name))
    return found


def test_every_library_error_derives_from_zpm_error_and_a_builtin() -> None:
    import importlib

    classes = _error_classes()
    names = {name for _, name in classes}
    assert {"ValidationError", "ScenarioError", "ConvergenceError", "SolveFailure"} <= names
    for module, name in classes:
        cls = getattr(importlib.import_module(module), name)
        assert issubclass(cls, zpm.ZpmError), f"{module}.{name}"
        if cls not in (zpm.ZpmError, errors.ReasonedError):
            # callers that catch ValueError / RuntimeError (OSError: a failed write) keep working
            builtin = ValueError | RuntimeError | OSError | TypeError
            assert issubclass(cls, builtin), f"{module}.{name}"


def test_every_exported_error_subclasses_zpm_error_and_is_where_it_is_defined() -> None:
    exported = [name for name in zpm.__all__ if name.endswith("Error")]
    assert exported[0] == "ZpmError" and zpm.ZpmError is errors.ZpmError
    assert "ZpmError" in errors.__all__
    raised = {name for _, name in _error_classes()} - {"ReasonedError", "SolveFailure"}
    # every error class a public call can raise is exported (WeightCountError through
    # its base CorrectionError; SolveFailure comes from zpm.workflow, the commands' steps)
    # StoreFileError never leaves the store (it becomes a CampaignError naming the file);
    # NotDataError is a zpm defect (a mode whose updates a store cannot hold), not input;
    # CommandReplanError is a CorrectionError too (a re-plan the mode did not fly)
    excused = {"WeightCountError", "StoreFileError", "NotDataError", "CommandReplanError"}
    assert raised - excused <= set(exported)
    for name in exported:
        assert issubclass(getattr(zpm, name), zpm.ZpmError), name
    builtin = {
        "ValidationError": ValueError,
        "ScenarioError": ValueError,
        "NominalError": ValueError,
        "CorrectionError": ValueError,
        "CampaignError": ValueError,
        "OutputError": ValueError,
        "OutputLockedError": ValueError,
        "ConvergenceError": RuntimeError,
        "ExecutorError": RuntimeError,
        "WriteError": OSError,
        "SensorError": ValueError,
        "ModeError": ValueError,
        "CommandTableError": ValueError,
    }
    assert set(builtin) == set(exported) - {"ZpmError"}
    for name, base in builtin.items():
        assert issubclass(getattr(zpm, name), base), name
