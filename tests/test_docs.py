"""Every code block of README.md and docs/**/*.md runs, so none can rot.

How each kind of block is checked:

* ``python`` — executed with ``exec`` in a fresh temporary directory (the
  working directory of the block); some blocks get a documented set-up
  (:data:`PYTHON_SETUP`) and checks of what they computed
  (:data:`PYTHON_CHECKS`);
* ``sh`` — every command line is run in a temporary directory: ``zpm ...``
  in this process (``helpers.zpm_here``), or against the cluster through the
  installed ``zpm`` script next to this Python, ``python ...``
  with this Python, ``make ...`` as ``make -n`` in the repository (the
  targets must exist and run the documented commands; running them here
  would recurse into this suite), ``dask scheduler`` / ``dask worker`` as a
  real loopback cluster.  Commands too long for the suite are run with the
  documented substitutions of :data:`SUBSTITUTIONS` (smaller ``--samples``
  and the like) or, for ``zpm demo`` and the README's ``zpm study``, covered by
  another test (:data:`COVERED_ELSEWHERE`);
* ``toml`` — parsed as a scenario; it must be a valid scenario and equal
  the built-in it shows;
* ``text`` — output listings, not commands: not executed, but each is
  checked against real output (:data:`LISTINGS` says where): the output
  layout of docs/cli.md against the files the README's commands write, the
  command reference of docs/cli.md against ``--help``, the store layout of
  docs/campaigns.md against its python block's campaign, its error listing
  message by message against the library;
* indented blocks (four spaces) — the one in docs/scenario-format.md is an
  error message, reproduced here.

A block of any other kind, or a listing without a reason, fails the suite.
"""

from __future__ import annotations

import os
import re
import shlex
import socket
import subprocess
import sys
import time
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from helpers import free_port, stop_group, zpm_here

from zpm import scenario

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
BIN = Path(sys.executable).parent
ZPM = BIN / "zpm"
DASK = BIN / "dask"
TIMEOUT_S = 300.0
STARTUP_TIMEOUT_S = 60.0


@dataclass(frozen=True)
class Block:
    path: Path
    line: int  # 1-based line of the opening fence (or first indented line)
    lang: str  # fence info string; "indented" for an indented block
    text: str

    @property
    def id(self) -> str:
        return f"{self.path.relative_to(ROOT)}:{self.line}:{self.lang}"


def blocks(path: Path) -> list[Block]:
    """Fenced blocks and indented (4-space) blocks of a Markdown file."""
    out: list[Block] = []
    lines = path.read_text(encoding="utf-8").splitlines()
    i = 0
    prev_blank = True
    while i < len(lines):
        line = lines[i]
        fence = re.match(r"^```(\S*)\s*$", line)
        if fence:
            start, body = i, []
            i += 1
            while i < len(lines) and not lines[i].startswith("```"):
                body.append(lines[i])
                i += 1
            assert i < len(lines), f"{path}:{start + 1}: unclosed code fence"
            out.append(Block(path, start + 1, fence.group(1) or "(none)", "\n".join(body) + "\n"))
            prev_blank = False
        elif prev_blank and line.startswith("    ") and line.strip():
            start, body = i, []
            while i < len(lines) and (lines[i].startswith("    ") or not lines[i].strip()):
                body.append(lines[i][4:])
                i += 1
            out.append(Block(path, start + 1, "indented", "\n".join(body).strip() + "\n"))
            prev_blank = True
            continue
        else:
            prev_blank = not line.strip()
        i += 1
    return out


ALL_BLOCKS = [b for p in DOCS for b in blocks(p)]


def _with(lang: str) -> list[Any]:
    return [pytest.param(b, id=b.id) for b in ALL_BLOCKS if b.lang == lang]


# ---------------------------------------------------------------------------
# what is not run, and why

#: Output listings (```text): a first line of each, and how it is checked.
LISTINGS = {
    "zpm-out/": "output layout of docs/cli.md: checked against the files the README's command "
    "block writes (_check_output_layout)",
    "Usage: zpm": "command reference of docs/cli.md: each command's --help, regenerated and "
    "compared by tests/test_cli_doc.py",
    "OUT/": "store layout of docs/campaigns.md: checked against the store its python block "
    "writes (_check_campaigns)",
    "samples: must be an integer": "error messages of docs/campaigns.md: each reproduced by "
    "test_campaign_error_listing",
}

#: Commands that are run by another test because they take minutes here (whole commands:
#: another option makes another command, run here).
COVERED_ELSEWHERE = {
    "zpm demo": "4-7 min: tests/test_cli.py::"
    "test_demo_writes_report_with_tables_figures_and_flights runs it with the benchmarks "
    "(make bench); tests/test_demo.py runs every demo step with a few samples",
    "zpm study iss-12a1-yaw90": "the study's campaigns of 250 samples take minutes: "
    "tests/test_study.py::test_the_study_command_flies_every_mode_and_names_the_recommended_one "
    "runs this command with 2 samples each (1 for the re-optimisation), the one end-to-end "
    "study of the suite",
}

#: Documented substitutions: (pattern in a command, replacement, why).
SUBSTITUTIONS = [
    (r"^(zpm timing \S+)$", r"\1 --cases 1 --repeats 1",
     "5 cases × 3 repeats take ~20 s; one of each times every method"),
    (r"--samples 100000", "--samples 40", "a 100,000-sample cluster campaign is a benchmark"),
    (r"--nworkers K", "--nworkers 1", "K is the reader's core count; one worker process here"),
]  # fmt: skip


def substitute(command: str) -> str:
    for pattern, repl, _why in SUBSTITUTIONS:
        command = re.sub(pattern, repl, command)
    return command


def commands(block: Block) -> list[str]:
    """Command lines of an sh block: comments dropped, ``\\`` continuations joined."""
    joined = block.text.replace("\\\n", " ")
    out = []
    for line in joined.splitlines():
        line = line.split(" #", 1)[0].strip() if not line.lstrip().startswith("#") else ""
        if line:
            out.append(" ".join(line.split()))
    return out


# ---------------------------------------------------------------------------
# running commands


def _env() -> dict[str, str]:
    return {**os.environ, "MPLBACKEND": "Agg"}


def run(command: str, cwd: Path, cluster: str | None = None) -> subprocess.CompletedProcess[str]:
    """Run a documented command in ``cwd``; it must exit 0.

    A ``zpm`` command against the cluster runs through the installed ``zpm`` script (a
    process of its own, as the reader's); the other ``zpm`` commands run in this process
    (``helpers.zpm_here``: the same parsing, library and exit status, its stderr checked
    for tracebacks and warnings too): what they test is that the documented command
    works, and an interpreter start per command was most of their cost.
    """
    argv = shlex.split(command)
    if argv[0] == "zpm":
        if cluster is None:
            proc = zpm_here(*argv[1:], cwd=cwd, timeout=TIMEOUT_S)
            assert proc.returncode == 0, f"{command!r} exited {proc.returncode}:\n{proc.stderr}"
            return proc
        assert ZPM.exists(), f"the zpm command is not installed next to {sys.executable}"
        argv[0] = str(ZPM)
        argv = [a.replace("tcp://HOST:8786", cluster) for a in argv]
    elif argv[0] == "python":
        argv[0] = sys.executable
    else:
        raise AssertionError(f"no runner for command {command!r}")
    proc = subprocess.run(
        argv, cwd=cwd, capture_output=True, text=True, timeout=TIMEOUT_S, env=_env()
    )
    assert proc.returncode == 0, f"{command!r} exited {proc.returncode}:\n{proc.stderr[-3000:]}"
    return proc


# ---------------------------------------------------------------------------
# a real Dask cluster, started with the documented commands


def _dask_commands() -> tuple[str, str]:
    """The ``dask scheduler`` and ``dask worker`` commands of docs/campaigns.md."""
    found = [c for b in ALL_BLOCKS if b.path.name == "campaigns.md" and b.lang == "sh"
             for c in commands(b) if c.startswith("dask ")]  # fmt: skip
    scheduler = [c for c in found if c.startswith("dask scheduler")]
    worker = [c for c in found if c.startswith("dask worker")]
    assert len(scheduler) == 1 and len(worker) == 1, found
    return scheduler[0], worker[0]


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """The documented ``dask scheduler`` and ``dask worker`` on a free loopback port.

    Substitutions: ``HOST:8786`` becomes ``127.0.0.1:<free port>`` and the
    scheduler gets ``--host 127.0.0.1 --port <port> --no-dashboard`` (other
    suites may be using 8786 and 8787 on this machine); ``K`` becomes 1.
    """
    distributed = pytest.importorskip("distributed")
    assert DASK.exists(), f"the dask command is not installed next to {sys.executable}"
    sched_cmd, worker_cmd = _dask_commands()
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    tmp = tmp_path_factory.mktemp("dask")
    argvs = [
        shlex.split(sched_cmd)[1:]
        + ["--host", "127.0.0.1", "--port", str(port), "--no-dashboard",
           "--dashboard-address", "127.0.0.1:0", "--idle-timeout", "600"],
        shlex.split(substitute(worker_cmd).replace("tcp://HOST:8786", address))[1:],
    ]  # fmt: skip
    procs: list[subprocess.Popen[bytes]] = []
    logs = [tmp / "scheduler.log", tmp / "worker.log"]
    try:
        for argv, log in zip(argvs, logs, strict=True):
            with open(log, "wb") as f:
                procs.append(
                    subprocess.Popen(
                        [str(DASK), *argv], stdout=f, stderr=subprocess.STDOUT,
                        stdin=subprocess.DEVNULL, start_new_session=True, cwd=tmp,
                    )
                )  # fmt: skip
            if len(procs) == 1:  # the scheduler accepts connections before the worker starts
                deadline = time.monotonic() + STARTUP_TIMEOUT_S
                while True:
                    assert procs[0].poll() is None, logs[0].read_text()
                    try:
                        socket.create_connection(("127.0.0.1", port), timeout=1.0).close()
                        break
                    except OSError:
                        assert time.monotonic() < deadline, "scheduler did not start"
                        time.sleep(0.2)
        with distributed.Client(address, timeout=STARTUP_TIMEOUT_S) as client:
            client.wait_for_workers(1, timeout=STARTUP_TIMEOUT_S)
        yield address
    finally:
        for proc in reversed(procs):
            stop_group(proc)


# ---------------------------------------------------------------------------
# python blocks


def _setup_scenario_format(tmp: Path) -> dict[str, Any]:
    """The block loads ``my-maneuver.toml`` and parses ``text``: provide both."""
    text = scenario.to_toml(scenario.load("iss-12a1-yaw90"))
    (tmp / "my-maneuver.toml").write_text(text.replace("iss-12a1-yaw90", "my-maneuver"))
    return {"text": text}


def _check_scenario_format(ns: dict[str, Any]) -> None:
    assert ns["s"] == scenario.load("iss-12a1-yaw90")
    assert scenario.loads(ns["text"]) == ns["s"]


def _check_campaigns(ns: dict[str, Any]) -> None:
    """The campaign ran, and its directory has the files of the store-layout listing."""
    res = ns["res"]
    assert res.summary["samples"] == 250
    assert res.columns["peak_momentum_pct"].shape == (250,)
    listing = next(b for b in ALL_BLOCKS if b.lang == "text" and b.text.startswith("OUT/"))
    names = re.findall(r"[\w.-]+\.(?:json|csv|npz)", listing.text)
    first_chunk = next(n for n in names if n.startswith("chunk-"))
    checked = 0
    for name in names:
        if name.startswith("chunk-") and name != first_chunk:
            continue  # "..." in the listing: how many chunks depends on the chunk size
        if name == "updates.npz":
            continue  # guided campaigns only (the block's is open loop)
        pattern = name.rsplit("-", 1)[0] + "-*.npz" if name == first_chunk else name
        found = list(Path("out/attitude").glob(pattern)) + list(
            Path("out/attitude/store").glob(pattern)
        )
        assert found, f"{name} of the store listing is not in out/attitude"
        checked += 1
    assert checked == 5


def _check_readme_api(ns: dict[str, Any]) -> None:
    """What the README says its example prints: open loop saturates, bound-aware 69.9 %."""
    s, sol = ns["s"], ns["nominal"]
    assert sol.formulation == "slack" and sol.peak_momentum <= s.h_max * (1 + 1e-6)
    assert ns["open_loop"].saturated and not ns["guided"].flight.saturated
    assert round(ns["guided"].flight.peak_momentum_pct, 1) == 69.9


#: A distinctive line of a python block → set-up (globals for its exec) and check.
PYTHON_SETUP = {'s = scenario.loads(text, source="label")': _setup_scenario_format}
PYTHON_CHECKS = {
    's = scenario.loads(text, source="label")': _check_scenario_format,
    'res = run_campaign(ctx, samples=250, out_dir="out/attitude")': _check_campaigns,
    "guided = zpm.fly_guided(": _check_readme_api,
}


def _hook(table: dict[str, Any], block: Block) -> Any:
    hits = [fn for key, fn in table.items() if key in block.text]
    assert len(hits) <= 1, block.id
    return hits[0] if hits else None


@pytest.mark.parametrize("block", _with("python"))
def test_python_block(block: Block, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    setup = _hook(PYTHON_SETUP, block)
    ns: dict[str, Any] = {"__name__": "__docs__"}
    if setup is not None:
        ns.update(setup(tmp_path))
    code = compile(block.text, block.id, "exec")
    exec(code, ns)  # noqa: S102 - the documentation's own code
    check = _hook(PYTHON_CHECKS, block)
    if check is not None:
        check(ns)


# ---------------------------------------------------------------------------
# sh blocks


def _is_cluster_block(block: Block) -> bool:
    """A block of the cluster recipe: it starts Dask or needs the scheduler it starts."""
    return "tcp://HOST:8786" in block.text or any(c.startswith("dask ") for c in commands(block))


@pytest.mark.parametrize("block", [p for p in _with("sh") if not _is_cluster_block(p.values[0])])
def test_sh_block(block: Block, tmp_path: Path) -> None:
    cmds = commands(block)
    assert cmds, f"{block.id}: empty sh block"
    for command in cmds:
        argv = shlex.split(command)
        if argv[0] == "make":
            _check_make_target(argv)
        elif command in COVERED_ELSEWHERE:
            continue
        else:
            proc = run(substitute(command), tmp_path)
            if argv[0] == "python" and "zpm.fly(" in command:
                # the README's one-liner: the flown peak sits just above h_max = 10,000
                assert 10000.0 <= float(proc.stdout) < 10100.0, proc.stdout
    if any(c.startswith("zpm solve") for c in cmds) and any(c == "zpm demo" for c in cmds):
        _check_output_layout(tmp_path)


def _check_make_target(argv: list[str]) -> None:
    """``make TARGET``: ``make -n TARGET`` in the repository shows the documented command."""
    if not (ROOT / "Makefile").is_file():
        pytest.skip("no Makefile: not a source checkout")
    documented = {"demo": "zpm demo --out zpm-out --force", "test": "pytest -q"}
    target = argv[1]
    assert target in documented, f"make {target}: no documented command to check it against"
    proc = subprocess.run(
        ["make", "-n", target], cwd=ROOT, capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stderr
    assert documented[target] in proc.stdout, proc.stdout


def _check_output_layout(out: Path) -> None:
    """The README's output-layout listing holds for what its commands just wrote."""
    listing = next(b for b in ALL_BLOCKS if b.lang == "text" and b.text.startswith("zpm-out/"))
    checked = 0
    for line in listing.text.splitlines()[1:]:
        fields = line.split()
        if not fields or not fields[0].endswith("/") or "..." in fields or "demo" in fields:
            continue
        directory = out / "zpm-out" / fields[0]
        for name in fields[1:]:
            if name in ("zpm", "solve", "simulate", "campaign"):
                continue
            pattern = name.rstrip("/")
            assert list(directory.glob(pattern)), f"{directory}/{name} of the listing is missing"
            checked += 1
    assert checked >= 10


CLUSTER_BLOCKS = [pytest.param(b, id=b.id) for b in ALL_BLOCKS if b.lang == "sh"
                  and _is_cluster_block(b)]  # fmt: skip


@pytest.mark.parametrize("block", CLUSTER_BLOCKS)
def test_cluster_block(block: Block, cluster: str, tmp_path: Path) -> None:
    """The cluster recipe: its Dask commands are the ones the ``cluster`` fixture started
    (those of docs/campaigns.md), its zpm commands run against that cluster."""
    started = _dask_commands()
    ran = 0
    for command in commands(block):
        if command.startswith("dask "):
            assert command in started, f"{command!r} is not the documented start-up command"
            continue
        run(substitute(command), tmp_path, cluster=cluster)
        (summary,) = tmp_path.glob("out/*/campaign.json")
        text = summary.read_text()
        assert '"executor": "dask"' in text and '"samples": 40' in text
        ran += 1
    assert ran <= 1


def test_the_cluster_recipe_is_complete() -> None:
    """Scheduler, worker and campaign all appear in docs/campaigns.md (the README links it)."""
    for name in ("campaigns.md",):
        cmds = [c for b in ALL_BLOCKS if b.path.name == name and b.lang == "sh"
                and _is_cluster_block(b) for c in commands(b)]  # fmt: skip
        assert [c.split()[:2] for c in cmds] == [
            ["dask", "scheduler"],
            ["dask", "worker"],
            ["zpm", "campaign"],
        ], (name, cmds)


# ---------------------------------------------------------------------------
# toml, text and indented blocks


@pytest.mark.parametrize("block", _with("toml"))
def test_toml_block_is_the_scenario_it_shows(block: Block) -> None:
    """A whole scenario must be the built-in it names; a fragment (tables without a
    ``name``) must be accepted by the loader when put into a built-in scenario."""
    data = tomllib.loads(block.text)
    if "name" in data:
        s = scenario.loads(block.text, source=block.id)
        assert s == scenario.load(s.name)
        return
    merged = tomllib.loads(scenario.to_toml(scenario.load("iss-13a1-recovery")))
    for table, values in data.items():
        merged.setdefault(table, {}).update(values)
    s = scenario._parse(merged, block.id)  # every key of the fragment is accepted
    assert s != scenario.load("iss-13a1-recovery")  # and changes the scenario


@pytest.mark.parametrize("block", _with("text"))
def test_text_block_is_a_listed_output_listing(block: Block) -> None:
    reasons = [why for first, why in LISTINGS.items() if block.text.startswith(first)]
    assert len(reasons) == 1, f"{block.id}: a text block without a reason in LISTINGS"


def test_indented_block_error_message_is_what_zpm_says(tmp_path: Path) -> None:
    (block,) = [
        b for b in ALL_BLOCKS if b.lang == "indented" and b.path.name == "scenario-format.md"
    ]
    assert block.path.name == "scenario-format.md"
    message = block.text.strip()
    text = scenario.to_toml(scenario.load("iss-12a1-yaw90")).replace(
        "h_max = 10000.0", "h_max = 14400.5"
    )
    (tmp_path / "my.toml").write_text(text)
    with pytest.raises(scenario.ScenarioError) as err:
        scenario.load(tmp_path / "my.toml")
    assert str(err.value).replace(str(tmp_path / "my.toml"), "my.toml") == message


#: The scheduler wait of test_campaign_error_listing's unreachable scheduler, s (the
#: listing's message is of the default, ``ExecutorOptions.connect_timeout_s``).
WAIT_S = 1.0
UNREACHABLE = "tcp://127.0.0.1:1"


def test_campaign_error_listing(
    iss12: scenario.Scenario, nominal12_z: Any, nominal12_s: Any, tmp_path: Path
) -> None:
    """Every message of the error listing of docs/campaigns.md is what the library raises."""
    from zpm.campaign.budget import check_budget
    from zpm.campaign.perturbations import CampaignError
    from zpm.campaign.runner import build_context, run_campaign
    from zpm.options import ExecutorOptions, GuidanceOptions

    ctx = build_context(iss12, nominal12_z, "attitude", 0)
    out = tmp_path / "c"
    calls = {
        "samples:": lambda: run_campaign(ctx, 0, out),
        "workers:": lambda: run_campaign(ctx, 5, out, workers=0),
        "executor:": lambda: run_campaign(ctx, 5, out, executor="threads"),
        "scheduler: only": lambda: run_campaign(ctx, 5, out, scheduler="tcp://127.0.0.1:1"),
        "scheduler: cannot reach": lambda: run_campaign(
            ctx, 5, out, executor="dask", scheduler=UNREACHABLE, connect_timeout_s=WAIT_S
        ),
        "range:": lambda: build_context(iss12, nominal12_z, "attitude", 0, {"attitude_deg": -1.0}),
        "update_interval:": lambda: build_context(
            iss12,
            nominal12_s,
            "attitude",
            0,
            command_interval=10.0,
            guidance=GuidanceOptions("noc", update_interval=15.0),
        ),
        "samples: 999": lambda: check_budget(999_999_999, "open", 1, 1, 1000, False),
        "factor:": lambda: build_context(iss12, nominal12_z, "spin", 0),
    }
    # needs a scheduler that no worker joins within 10 s: a test of its own, with a shorter
    # wait, in tests/test_dask_cluster.py (test_scheduler_without_workers_is_reported)
    # and a peer that accepts TCP but is not Dask: tests/test_reliability.py
    elsewhere = ("scheduler: no workers joined", "scheduler: tcp://127.0.0.1:8080")
    listing = next(b for b in ALL_BLOCKS if b.lang == "text" and b.text.startswith("samples:"))
    checked = 0
    for message in listing.text.strip().splitlines():
        if message.startswith(elsewhere):
            continue
        (key,) = [
            k
            for k in calls
            if message.startswith(k)
            and not (k == "samples:" and message.startswith("samples: 999"))
        ]
        with pytest.raises(CampaignError) as err:
            calls[key]()
        got = str(err.value)
        if key == "scheduler: cannot reach":
            # a refused port fails at once (OSError) or after Dask's retries until the
            # deadline (TimeoutError), depending on timing: the listing shows one of them
            got = got.replace("(TimeoutError)", "(OSError)")
            # the listing shows the default wait; Dask retries a refused port until the
            # deadline, so the library is asked with a short one, the rest of the message
            # compared character by character
            default = f" within {ExecutorOptions().connect_timeout_s:g} s "
            assert default in message, message
            message = message.replace(default, f" within {WAIT_S:g} s ")
        assert got == message
        checked += 1
    assert checked == len(calls)
    assert not out.exists()  # bad arguments stop before anything is written


def test_every_block_has_a_runner() -> None:
    kinds = {"python", "sh", "toml", "text", "indented"}
    unknown = [b.id for b in ALL_BLOCKS if b.lang not in kinds]
    assert not unknown, f"code blocks of no known kind (tag them or add a runner): {unknown}"
    found = {(b.path.name, b.lang) for b in ALL_BLOCKS}
    assert ("README.md", "python") in found and ("method.md", "python") in found
    assert ("scenario-format.md", "toml") in found
