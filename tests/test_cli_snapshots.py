"""The ``zpm`` command's help, outputs and exit codes against recorded snapshots.

``tests/data/cli/`` holds what the command printed before the CLI became a package
(``zpm --help``, every ``zpm COMMAND --help``, ``zpm scenarios``, and the exit status
and first stderr line of bad-input invocations that fail before any work).  The
refactored command must print the same, except for the documented renames, applied
here as explicit substitutions (CHANGELOG.md):

* ``--nodes`` is now ``--order`` (``--nodes`` still works, with a deprecation warning);
* formulation Z is now named ``inequality`` (``zpm`` is still accepted as an alias);
* campaigns have one more column (``updates_fallback``), so the result sizes of the
  two budget refusals in ``errors.json`` grew (9.8 to 11.5 GB, 4.8e3 to 5.63e3 GB; the
  Bayesian estimate's five columns of issue 20 are counted too);
* a guidance mode was added, ``scp`` (listed after ``reopt``).

Re-recorded for issue 17 (a default study that answers in minutes): ``help-study.txt``
(``--reopt-samples`` defaults to 25, ``--full``, the plan and estimate) and the study
budget refusal of ``errors.json`` (its re-optimisation campaigns count 25 samples each).

Re-record (only for an intended change, documented in CHANGELOG.md) with
``python tests/test_cli_snapshots.py --record``.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Any

import pytest

DATA = Path(__file__).parent / "data" / "cli"
ISS12 = "iss-12a1-yaw90"
COMMANDS = ("scenarios", "solve", "simulate", "campaign", "timing", "study", "demo")

# old text -> new text: the documented renames (and nothing else); help texts are
# compared without whitespace, as a longer name rewraps a paragraph
RENAMES: tuple[tuple[str, str], ...] = (
    # --order is the LGL order option; --nodes its deprecated (hidden) alias
    ("--nodes", "--order"),
    # formulation Z is named "inequality"; "zpm" is still accepted (not listed)
    ("[zpm|slack]", "[inequality|slack]"),
    ("'zpm', 'slack'", "'inequality', 'slack'"),
    ("zpm: formulation Z,", "inequality: formulation Z,"),
    ("[default: zpm]", "[default: inequality]"),
    ("(default zpm;", "(default inequality;"),
    ("Default: zpm open loop", "Default: inequality open loop"),
    ("formulations zpm and slack", "formulations inequality and slack"),
    ("iss-12a1-yaw90-zpm-flight", "iss-12a1-yaw90-inequality-flight"),
    ("12A.1 zpm nominal", "12A.1 inequality nominal"),
    # a guidance mode was added: scp, sequential convex re-planning (CHANGELOG.md)
    ("|reopt|noc-thesis|", "|reopt|scp|noc-thesis|"),
    (
        "the benchmark), noc-thesis / mpc-thesis",
        "the benchmark), scp (sequential convex re-planning about the plan in flight, hard "
        "cap below h_sat), noc-thesis / mpc-thesis",
    ),
    # the --guidance help is written from the mode registry (zpm.modes), one entry a mode
    (
        "noc-thesis / mpc-thesis (the thesis's exact laws, reference variants)",
        "noc-thesis (the thesis's exact NOC law, a reference variant), mpc-thesis (the "
        "thesis's exact MPC law, a reference variant)",
    ),
    ("reopt, noc-thesis, mpc-thesis", "reopt, scp, noc-thesis, mpc-thesis"),
    ("bounded,reopt,noc-thesis", "bounded,reopt,scp,noc-thesis"),
    (
        "49 campaigns (4,200,000,175 samples in all) would assemble about 4.23e+03 GB",
        "56 campaigns (4,900,000,175 samples in all) would assemble about 5.63e+03 GB",
    ),
    # re-optimisation campaigns fly the full sample count unless told otherwise
    (
        "(one NLP solve per sample and update). [default: 10; x>=1]",
        "(one capped NLP solve per sample and update, sample by sample). "
        "Default: the campaign's own count. [x>=1]",
    ),
    # campaign and study fly a solved nominal with --nominal; a campaign's default nominal
    # is the slack one every guided mode flies (one open-loop baseline, issue 18)
    (
        "momentum=3000). --formulation [inequality|slack] Formulation of the nominal flown "
        "(solved by this run, not saved). Default: inequality open loop, slack with "
        "--guidance other than open.",
        "momentum=3000). --nominal DIR Fly the nominal in DIR/nominal.json (or this .json "
        "file) written by 'zpm solve' for the same scenario, verified on load. Default: "
        "solve the nominal first (not saved). --formulation [inequality|slack] Formulation "
        "of the nominal flown (solved by this run, not saved; with --nominal it must "
        "match). Default: slack, the nominal every guided mode flies, so open loop and the "
        "guided modes are compared on the same nominal.",
    ),
    # a guidance mode was added: commands, the command re-plan through the PD loop
    # (issue 21); a study flies it only when named (zpm.modes.Mode.in_study)
    ("|reopt|scp|noc-thesis|", "|reopt|scp|commands|noc-thesis|"),
    ("reopt, scp, noc-thesis,", "reopt, scp, commands, noc-thesis,"),
    (
        "below h_sat, the recommended mode), noc-thesis",
        "below h_sat, the recommended mode), commands (re-plans the command table through "
        "the PD loop on the command grid, scp as fallback), noc-thesis",
    ),
    (
        "study.json names the recommended one. [default:",
        "study.json names the recommended one. Flown only when named (an NLP per sample and "
        "update): commands. [default:",
    ),
    (
        "[default: 25; x>=1] --full The full study:",
        "[default: 25; x>=1] --nominal DIR Fly the formulation-slack nominal in "
        "DIR/nominal.json (or this .json file) written by 'zpm solve SCENARIO --formulation "
        "slack', verified on load; every mode, open loop included, flies it. Default: solve "
        "it first (not saved). --full The full study:",
    ),
)


def _prepare(root: Path) -> None:
    """Files some invocations need: an empty nominal directory, existing results."""
    (root / "empty").mkdir()
    (root / "solved").mkdir()
    (root / "solved" / "nominal.json").write_text("{}")
    (root / "camp" / "store").mkdir(parents=True)
    (root / "study").mkdir()
    (root / "study" / "study.json").write_text("{}")
    (root / "demo").mkdir()
    (root / "demo" / "report.md").write_text("# old")


# Bad input that fails before any solve: name -> argv (split on spaces); "{root}" is the
# working directory, "{iss}" the 12A.1 scenario.
INVOCATIONS: dict[str, str] = {
    "no-args": "",
    "unknown-command": "frobnicate",
    "unknown-scenario": "solve no-such-scenario",
    "nodes-too-small": "solve {iss} --nodes 3",
    "nodes-not-integer": "solve {iss} --nodes ten",
    "formulation-unknown": "solve {iss} --formulation qp",
    "solve-existing-out": "solve {iss} --out {root}/solved",
    "simulate-nominal-and-nodes": "simulate {iss} --nominal {root}/solved --nodes 10",
    "simulate-empty-nominal-dir": "simulate {iss} --nominal {root}/empty",
    "simulate-update-interval-zero": "simulate {iss} --guidance noc --update-interval 0",
    "simulate-update-interval-text": "simulate {iss} --update-interval often",
    "simulate-guidance-zpm": "simulate {iss} --guidance noc --formulation zpm",
    "simulate-mpc-q-without-mpc": "simulate {iss} --mpc-q 1",
    "simulate-mpc-q-count": "simulate {iss} --guidance mpc --mpc-q 1,2",
    "simulate-solver-open": "simulate {iss} --solver reference",
    "simulate-attitude-two": "simulate {iss} --perturb-attitude 1,2",
    "campaign-samples-zero": "{camp} --samples 0",
    "campaign-range-twice": "{camp} --range attitude_deg=1 --range attitude_deg=2",
    "campaign-range-key": "{camp} --range rate_mdeg_s=1",
    "campaign-scheduler-local": "{camp} --scheduler tcp://h:1",
    "campaign-scheduler-workers": "{camp} --executor dask --scheduler tcp://h:1 --workers 2",
    "campaign-resume-force": "{camp} --resume --force",
    "campaign-budget": "{camp} --samples 10000000 --guidance reopt",
    "campaign-existing-store": "{camp} --out {root}/camp",
    "campaign-connect-timeout": "{camp} --connect-timeout 100000",
    "timing-update-interval": "timing {iss} --update-interval -1",
    "study-modes": "study {iss} --modes noc,open",
    "study-samples": "study {iss} --samples 100000000",
    "study-existing": "study {iss} --out {root}/study",
    "demo-existing": "demo --out {root}/demo",
}
CAMPAIGN = "campaign {iss} --factor attitude"


def _invoke(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    from zpm import cli

    code = cli.run(argv)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def _argv(template: str, root: Path) -> list[str]:
    text = template.replace("{camp}", CAMPAIGN).replace("{iss}", ISS12)
    return [a.replace("{root}", str(root)) for a in text.split()]


def _help_cases() -> list[tuple[str, list[str]]]:
    return [("zpm", ["--help"])] + [(cmd, [cmd, "--help"]) for cmd in COMMANDS]


def _unwrapped(text: str) -> str:
    """``text`` without whitespace (line breaks move when a name gets longer)."""
    return "".join(text.split())


def _renamed(text: str) -> str:
    for old, new in RENAMES:
        text = text.replace(old, new)
    return text


def _first_line(err: str, root: Path) -> str:
    lines = err.strip().splitlines()
    # a deprecation warning comes first; the snapshot is of the error line
    lines = [line for line in lines if not line.startswith("zpm: warning: ")] or [""]
    return lines[0].replace(str(root), "{root}")


@pytest.fixture(autouse=True)
def _fixed_width(monkeypatch: pytest.MonkeyPatch) -> None:
    """Help text is wrapped at the terminal width: fix it, as the snapshots were taken."""
    monkeypatch.setenv("COLUMNS", "80")


@pytest.mark.parametrize(("name", "argv"), _help_cases(), ids=[n for n, _ in _help_cases()])
def test_help_is_unchanged_but_for_the_renames(
    name: str, argv: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, err = _invoke(argv, capsys)
    assert (code, err) == (0, "")
    recorded = " ".join((DATA / f"help-{name}.txt").read_text().split())
    expected = _unwrapped(_renamed(recorded))
    assert _unwrapped(out) == expected


def test_scenarios_output_is_unchanged(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = _invoke(["scenarios"], capsys)
    assert (code, err) == (0, "")
    assert out == (DATA / "scenarios.txt").read_text()


def test_bad_input_exit_codes_and_errors_are_unchanged_but_for_the_renames(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    expected = json.loads((DATA / "errors.json").read_text())
    assert list(INVOCATIONS) == list(expected)
    _prepare(tmp_path)
    monkeypatch.chdir(tmp_path)  # default output directories land here (none is made)
    for name, template in INVOCATIONS.items():
        args = [_renamed_arg(a) for a in _argv(template, tmp_path)]
        code, _, err = _invoke(args, capsys)
        want = expected[name]
        assert (name, code, _first_line(err, tmp_path)) == (
            name,
            want["exit"],
            _renamed(want["stderr"]),
        )
    assert not (tmp_path / "zpm-out").exists()  # failed before any work


def _renamed_arg(arg: str) -> str:
    return dict(RENAMES).get(arg, arg) if arg.startswith("--") else arg


def _record() -> None:  # pragma: no cover - run by hand, see the module docstring
    import tempfile

    class _Capture:
        def readouterr(self) -> Any:
            out, err = sys.stdout.getvalue(), sys.stderr.getvalue()  # type: ignore[attr-defined]
            sys.stdout.seek(0), sys.stdout.truncate(0)
            sys.stderr.seek(0), sys.stderr.truncate(0)
            return type("C", (), {"out": out, "err": err})

    import io

    os.environ["COLUMNS"] = "80"
    DATA.mkdir(parents=True, exist_ok=True)
    real_out, real_err = sys.stdout, sys.stderr
    capture = _Capture()
    results: dict[str, dict[str, object]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        _prepare(root)
        os.chdir(root)
        sys.stdout, sys.stderr = io.StringIO(), io.StringIO()
        try:
            for name, argv in _help_cases():
                code, out, err = _invoke(argv, capture)  # type: ignore[arg-type]
                assert (code, err) == (0, ""), (name, code, err)
                (DATA / f"help-{name}.txt").write_text(out)
            code, out, err = _invoke(["scenarios"], capture)  # type: ignore[arg-type]
            (DATA / "scenarios.txt").write_text(out)
            for name, template in INVOCATIONS.items():
                code, _, err = _invoke(_argv(template, root), capture)  # type: ignore[arg-type]
                results[name] = {"argv": template, "exit": code, "stderr": _first_line(err, root)}
        finally:
            sys.stdout, sys.stderr = real_out, real_err
    (DATA / "errors.json").write_text(json.dumps(results, indent=1, ensure_ascii=False) + "\n")
    print(f"recorded {len(results)} invocations and {len(_help_cases())} help texts in {DATA}")


if __name__ == "__main__":
    if sys.argv[1:] == ["--record"]:
        _record()
    else:
        sys.exit(f"usage: python {sys.argv[0]} --record")


def test_the_old_names_still_work(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``--formulation zpm`` is formulation Z (written as ``inequality``); ``--nodes`` is
    ``--order``, with one deprecation line."""
    from zpm import cli

    out = tmp_path / "z"
    argv = ["solve", ISS12, "--formulation", "zpm", "--nodes", "8", "--out", str(out)]
    assert cli.run(argv) == 0
    err = capsys.readouterr().err
    assert err.splitlines()[0] == (
        "zpm: warning: --nodes is deprecated; use --order (the same LGL order N)"
    )
    assert "formulation inequality, LGL order N = 8" in err
    data = json.loads((out / "nominal.json").read_text())
    assert (data["formulation"], data["order"]) == ("inequality", 8)
    assert cli.run(["solve", ISS12, "--order", "8", "--nodes", "8", "--out", str(out)]) == 2
    assert "--nodes is the deprecated alias of --order" in capsys.readouterr().err
