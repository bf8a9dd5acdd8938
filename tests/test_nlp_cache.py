"""The NLP's functions and their cross-process cache (zpm.nominal.nlp_functions, zpm.nominal.cache).

* The assembled derivatives are CasADi's own derivatives of the NLP's oracle.
* A cached build gives bit-identical solutions (the same graphs, evaluated in
  the same order).
* A changed problem never loads a stale build; a damaged entry is rebuilt; two
  processes building one entry both succeed; an unwritable directory falls back
  to building in memory.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import subprocess
import sys
import textwrap
from collections.abc import Iterator
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from ocp_cases import double_integrator

from zpm import scenario
from zpm.lgl import mesh
from zpm.nominal import cache, model, problem
from zpm.nominal import transcription as transcription_module
from zpm.nominal.transcription import Transcription


@pytest.fixture
def cache_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """A fresh cache directory for this test, and no transcription cached in the process.

    The model functions are dropped afterwards too: a test may have changed the model.
    """
    monkeypatch.setenv(cache.ENV_DIR, str(tmp_path))
    problem.transcription.cache_clear()
    yield tmp_path / "nlp"
    problem.transcription.cache_clear()
    model.model_functions_cached.cache_clear()


def entries(where: Path) -> list[Path]:
    return sorted(where.glob(f"*{cache.SUFFIX}")) if where.is_dir() else []


# ---------------------------------------------------------------------------
# the functions


@pytest.mark.parametrize(
    ("formulation", "grid", "torque_limit", "peak"),
    [
        ("slack", 7, False, False),
        ("inequality", 7, True, True),
        ("inequality", mesh([4, 5, 3], [0.3, 0.7]), False, False),
        ("slack", mesh([4, 5], [0.4]), True, False),
        ("inequality", mesh([3, 4], [0.5]), True, True),
    ],
)
def test_assembled_derivatives_are_casadis_derivatives_of_the_oracle(
    cache_dir: Path, formulation: str, grid: object, torque_limit: bool, peak: bool
) -> None:
    """∂g/∂z, ∇f and triu ∇²(σf + λᵀg) assembled from node blocks equal CasADi's AD of (f, g).

    CasADi differentiates the oracle as a whole (its own sparsity detection and
    colouring): an independent derivation of the same matrices.  Same pattern,
    values equal to rounding at a random point (every entry exercised, the free
    variable γ and the junction rows included).
    """
    tr = problem.transcription(formulation, grid, torque_limit, peak)  # type: ignore[arg-type]
    fns = tr._functions
    reference = fns.oracle.factory(
        "reference",
        ["x", "p", "lam:f", "lam:g"],
        ["g", "jac:g:x", "grad:f:x", "triu:hess:gamma:x:x"],
        {"gamma": ["f", "g"]},
    )
    rng = np.random.default_rng(3)
    z, p = rng.normal(size=tr.n_decision), rng.normal(size=tr.n_parameters)
    lam_f, lam_g = rng.normal(), rng.normal(size=tr._lbg.size)
    g_ref, jac_ref, grad_ref, hess_ref = reference(z, p, lam_f, lam_g)
    g, jac = fns.jac_g(z, p)
    _, grad = fns.grad_f(z, p)
    hess = fns.hess_lag(z, p, lam_f, lam_g)
    assert jac.sparsity() == ca.DM(jac_ref).sparsity()
    assert hess.sparsity() == ca.DM(hess_ref).sparsity()
    for mine, theirs in ((g, g_ref), (jac, jac_ref), (grad, grad_ref), (hess, hess_ref)):
        a, b = np.asarray(ca.densify(mine)), np.asarray(ca.densify(ca.DM(theirs)))
        assert np.max(np.abs(a - b)) <= 1e-14 * max(1.0, np.max(np.abs(b)))


# ---------------------------------------------------------------------------
# the cache: where, on/off


def test_directory_follows_the_environment(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv(cache.ENV_DIR, str(tmp_path / "c"))
    assert cache.directory() == tmp_path / "c" / "nlp"
    for off in ("off", "OFF", "0", "none"):
        monkeypatch.setenv(cache.ENV_DIR, off)
        assert cache.directory() is None
    monkeypatch.delenv(cache.ENV_DIR)
    if sys.platform.startswith("linux"):
        monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
        assert cache.directory() == tmp_path / "xdg" / "zpm" / "nlp"
        monkeypatch.setenv("XDG_CACHE_HOME", "relative/path")  # invalid by the XDG spec
        assert cache.directory() == Path.home() / ".cache" / "zpm" / "nlp"


def test_off_writes_nothing(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv(cache.ENV_DIR, "off")
    monkeypatch.chdir(tmp_path)
    tr = Transcription(double_integrator(), 6)
    assert not tr.from_cache
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------------
# the cache: same problem, same answer


def _solve_pair(sc: scenario.Scenario, formulation: str, grid: object) -> tuple[object, object]:
    """(built in memory, loaded from the cache) solutions of one problem."""
    problem.transcription.cache_clear()
    built = problem.solve(sc, formulation, mesh=grid)
    assert not problem._transcription_for(sc, formulation, grid).from_cache  # type: ignore[arg-type]
    problem.transcription.cache_clear()
    loaded = problem.solve(sc, formulation, mesh=grid)
    assert problem._transcription_for(sc, formulation, grid).from_cache  # type: ignore[arg-type]
    return built, loaded


@pytest.mark.parametrize(
    ("formulation", "grid", "torque"),
    [
        ("slack", mesh(12), False),
        ("inequality", mesh([6, 6], [0.5]), True),
    ],
)
def test_a_loaded_build_solves_bit_identically(
    cache_dir: Path, formulation: str, grid: object, torque: bool
) -> None:
    """The loaded functions are the built graphs: the same IPOPT run, to the last bit."""
    sc = scenario.load("iss-12a1-yaw90")
    if torque:
        sc = dataclasses.replace(sc, torque_max=150.0)  # ft·lbf, as in test_lowest_peak
    built, loaded = _solve_pair(sc, formulation, grid)
    assert len(entries(cache_dir)) == 1
    for name in ("states", "controls", "costates", "path_multipliers", "nu_terminal"):
        assert np.array_equal(getattr(built, name), getattr(loaded, name)), name
    assert built.iterations == loaded.iterations  # type: ignore[attr-defined]


# ---------------------------------------------------------------------------
# the cache: a changed problem is another entry


def test_every_structural_change_is_another_entry(
    cache_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Mesh, order, formulation, torque limit, peak design, model expression, zpm version,
    the code that builds the NLP: each change gives another key; IPOPT options do not."""
    base = problem.transcription("inequality", 8)
    assert not base.from_cache
    keys = {cache.key(base.structure())}

    def key_of(tr: Transcription) -> str:
        return cache.key(tr.structure())

    changed = [
        problem.transcription("inequality", 9),
        problem.transcription("inequality", mesh([4, 4], [0.5])),
        problem.transcription("inequality", mesh([4, 4], [0.4])),
        problem.transcription("slack", 8),
        problem.transcription("inequality", 8, torque_limit=True),
        problem.transcription("inequality", 8, peak=True),
    ]
    for tr in changed:
        assert not tr.from_cache
        keys.add(key_of(tr))
    assert len(keys) == 1 + len(changed)
    assert len(entries(cache_dir)) == len(keys)

    # the same problem with other IPOPT options is the same entry
    other = Transcription(base.ocp, 8, ipopt_options={"tol": 1e-9})
    assert other.from_cache and key_of(other) == key_of(base)

    # the zpm version and the source of the NLP's construction are in every key
    with monkeypatch.context() as patch:
        patch.setattr(cache, "__version__", "0.0.0-other")
        assert key_of(base) not in keys
    with monkeypatch.context() as patch:
        patch.setattr(transcription_module, "_source_hash", lambda: "edited source")
        assert key_of(base) not in keys
    assert key_of(base) in keys


def test_bound_values_and_the_lgl_numbers_are_in_the_key(
    cache_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A path bound's value (not only its presence), the numpy version and the bits of
    the LGL nodes the build bakes in each give another entry."""
    x, u, p = ca.SX.sym("x", 2), ca.SX.sym("u", 1), ca.SX.sym("p", 0)
    base = dataclasses.replace(
        double_integrator(),
        path=ca.Function("g", [x, u, p], [u]),
        path_lower=(-2.0,),
        path_upper=(2.0,),
    )
    first = Transcription(base, 6)
    looser = Transcription(dataclasses.replace(base, path_upper=(3.0,)), 6)
    unbounded = Transcription(dataclasses.replace(base, path=None, path_lower=(), path_upper=()), 6)
    assert not first.from_cache and not looser.from_cache and not unbounded.from_cache
    keys = {cache.key(tr.structure()) for tr in (first, looser, unbounded)}
    assert len(keys) == 3 and len(entries(cache_dir)) == 3
    assert Transcription(base, 6).from_cache  # the same problem again: loaded

    with monkeypatch.context() as patch:
        patch.setattr(cache.np, "__version__", "0.0-other")
        assert cache.key(first.structure()) not in keys
    with monkeypatch.context() as patch:  # a node moved by one ulp: another build
        patch.setattr(transcription_module, "_lgl_digest", lambda orders: "other nodes")
        assert cache.key(first.structure()) not in keys
    assert cache.key(first.structure()) in keys


def test_a_changed_model_constant_never_loads_the_stale_build(
    cache_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The model's expression is in the key: a changed gravity-gradient constant is
    rebuilt, and the rebuilt NLP evaluates the changed dynamics."""
    stale = problem.transcription("inequality", 8)
    original = model.rigid_body_rhs

    def stronger_gravity_gradient(
        x: ca.SX, u: ca.SX, j: ca.SX, jinv: ca.SX, bias: ca.SX | None = None
    ) -> ca.SX:
        rhs = original(x, u, j, jinv, bias)
        c2, c3 = model._dcm_columns(x[6:10])
        extra = ca.mtimes(jinv, 0.1 * ca.cross(c3, ca.mtimes(j, c3)))  # 3 ω² → 3.1 ω²
        return ca.vertcat(rhs[0:3] + extra, rhs[3:])

    monkeypatch.setattr(model, "rigid_body_rhs", stronger_gravity_gradient)
    model.model_functions_cached.cache_clear()
    problem.transcription.cache_clear()
    fresh = problem.transcription("inequality", 8)
    assert not fresh.from_cache
    assert cache.key(fresh.structure()) != cache.key(stale.structure())
    sc = scenario.load("iss-12a1-yaw90")
    params = np.append(problem.scaled_parameters(sc, "inequality"), 1.0)
    z = np.random.default_rng(1).normal(size=fresh.n_decision)
    g_stale = np.asarray(stale._functions.oracle(z, params)[1])
    g_fresh = np.asarray(fresh._functions.oracle(z, params)[1])
    assert not np.allclose(g_stale, g_fresh)
    # and a build of the changed model without the cache is what was loaded from it
    problem.transcription.cache_clear()
    again = problem.transcription("inequality", 8)
    assert again.from_cache
    no_cache = Transcription(again.ocp, 8, cache=False)
    assert np.array_equal(
        np.asarray(again._functions.oracle(z, params)[1]),
        np.asarray(no_cache._functions.oracle(z, params)[1]),
    )


# ---------------------------------------------------------------------------
# the cache: damaged, concurrent, unwritable


def _damage(path: Path, how: str, other: Path | None = None) -> None:
    data = path.read_bytes()
    head, _, payload = data.partition(b"\n")
    if how == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif how == "flipped":
        i = len(head) + 1 + len(payload) // 3
        path.write_bytes(data[:i] + bytes([data[i] ^ 0x01]) + data[i + 1 :])
    elif how == "empty":
        path.write_bytes(b"")
    elif how == "garbage header":
        path.write_bytes(b"not json\n" + payload)
    elif how == "unreadable payload":  # consistent header, but not CasADi's serialization
        junk = b"zpm" * 1000
        header = json.loads(head)
        header.update(size=len(junk), sha256=hashlib.sha256(junk).hexdigest())
        path.write_bytes(json.dumps(header).encode() + b"\n" + junk)
    elif how == "another problem's entry":  # valid entry of another structure under this key
        assert other is not None
        other_head, _, other_payload = other.read_bytes().partition(b"\n")
        header = json.loads(other_head)
        header["key"] = path.stem
        path.write_bytes(json.dumps(header).encode() + b"\n" + other_payload)
    else:
        raise AssertionError(how)


@pytest.mark.parametrize(
    "how",
    [
        "truncated",
        "flipped",
        "empty",
        "garbage header",
        "unreadable payload",
        "another problem's entry",
    ],
)
def test_a_damaged_entry_is_rebuilt_and_the_solve_is_correct(
    cache_dir: Path, how: str, caplog: pytest.LogCaptureFixture
) -> None:
    sc = scenario.load("iss-12a1-yaw90")
    grid = mesh(10)
    reference = problem.solve(sc, "slack", mesh=grid)
    other = problem.transcription("slack", 9)
    entry = cache.entry_path(problem._transcription_for(sc, "slack", grid).structure())
    other_entry = cache.entry_path(other.structure())
    assert entry is not None and entry.is_file() and other_entry is not None
    _damage(entry, how, other=other_entry)
    structure = problem._transcription_for(sc, "slack", grid).structure()
    # the cache refuses every damaged file but the last, which is a whole entry
    # (of order 9): there the transcription refuses the functions' shapes
    assert (cache.load(structure) is None) == (how != "another problem's entry")
    problem.transcription.cache_clear()
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger=cache.__name__):
        again = problem.solve(sc, "slack", mesh=grid)
    assert not problem._transcription_for(sc, "slack", grid).from_cache
    # one line says which entry, that it is rebuilt, and that nothing is lost
    lines = [r.getMessage() for r in caplog.records if r.name == cache.__name__]
    assert len(lines) == 1, lines
    assert entry.name in lines[0] and "rebuilding it, nothing is lost" in lines[0]
    assert np.array_equal(again.states, reference.states)
    assert np.array_equal(again.costates, reference.costates)
    # the rebuild replaced the damaged entry
    problem.transcription.cache_clear()
    assert problem._transcription_for(sc, "slack", grid).from_cache


_BUILD_SCRIPT = textwrap.dedent(
    """
    import sys
    from zpm import scenario
    from zpm.nominal import problem
    sol = problem.solve(scenario.load("iss-12a1-yaw90"), "slack", order=11)
    tr = problem.transcription("slack", 11)
    print(tr.from_cache, repr(sol.cost))
    """
)


_SOLVE_BOTH = textwrap.dedent(
    """
    import json
    from zpm import scenario
    from zpm.nominal import problem
    sc = scenario.load("iss-12a1-yaw90")
    rows = []
    for formulation in ("slack", "inequality"):
        sol = problem.solve(sc, formulation)
        tr = problem._transcription_for(sc, formulation, problem.scenario_mesh(sc))
        rows.append([tr.from_cache, sol.iterations, sol.cost])
    print(json.dumps(rows))
    """
)


def test_fresh_processes_solve_alike_with_a_cold_a_warm_and_no_cache(cache_dir: Path) -> None:
    """What a user sees: the first solve of a fresh process (12A.1, both formulations)
    takes the same iterations to the same cost whether the NLP was built and stored
    (cold), loaded (warm) or built with the cache off."""

    def run(root: str) -> list[list[object]]:
        env = {**os.environ, cache.ENV_DIR: root}
        out = subprocess.run(
            [sys.executable, "-c", _SOLVE_BOTH],
            env=env,
            capture_output=True,
            text=True,
            timeout=240,
        )
        assert out.returncode == 0, out.stderr
        return list(json.loads(out.stdout.splitlines()[-1]))

    cold, warm, off = run(str(cache_dir.parent)), run(str(cache_dir.parent)), run("off")
    assert [row[0] for row in cold + warm + off] == [False, False, True, True, False, False]
    assert len(entries(cache_dir)) == 2
    for a, b, c in zip(cold, warm, off, strict=True):
        assert a[1] == b[1] == c[1]  # iterations
        for other in (b, c):
            assert abs(float(other[2]) - float(a[2])) <= 1e-12 * abs(float(a[2]))  # type: ignore[arg-type]


def test_concurrent_processes_building_one_entry_all_succeed(cache_dir: Path) -> None:
    """Four processes start cold on the same entry at once: each solves, the entry left
    behind is whole (a fifth process loads it), and no temporary file is left."""
    env = {**os.environ, cache.ENV_DIR: str(cache_dir.parent)}
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", _BUILD_SCRIPT],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for _ in range(4)
    ]
    outputs = [proc.communicate(timeout=240) for proc in procs]
    assert [proc.returncode for proc in procs] == [0] * 4, [err for _, err in outputs]
    costs = {out.split()[1] for out, _ in outputs}
    assert len(costs) == 1  # every process found the same optimum, bit for bit
    assert len(entries(cache_dir)) == 1
    assert not list(cache_dir.glob("*.tmp"))
    last = subprocess.run(
        [sys.executable, "-c", _BUILD_SCRIPT], env=env, capture_output=True, text=True, timeout=240
    )
    assert last.returncode == 0, last.stderr
    assert last.stdout.split() == ["True", costs.pop()]


def test_an_unwritable_directory_builds_in_memory_with_one_warning(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    monkeypatch.setenv(cache.ENV_DIR, str(blocker))  # its nlp/ cannot be created
    with caplog.at_level(logging.WARNING, logger=cache.__name__):
        first = Transcription(double_integrator(), 6)
        second = Transcription(double_integrator(), 7)
    assert not first.from_cache and not second.from_cache
    warnings = [r for r in caplog.records if r.name == cache.__name__]
    assert len(warnings) == 1
    message = warnings[0].getMessage()
    assert str(blocker) in message and cache.ENV_DIR in message and "\n" not in message
    result = first.solve(np.zeros(0), 1.0, np.zeros((7, 2)), np.zeros((7, 1)))
    assert result.success


def test_large_entries_are_not_written(cache_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(cache, "MAX_ENTRY_BYTES", 1000)
    tr = Transcription(double_integrator(), 6)
    assert not tr.from_cache
    assert entries(cache_dir) == []


def test_pruning_removes_the_least_recently_used_entries(tmp_path: Path) -> None:
    now = 1.7e9
    for i in range(6):
        entry = tmp_path / f"{i:02d}{cache.SUFFIX}"
        entry.write_bytes(b"x" * 100)
        os.utime(entry, (now + i, now + i))  # entry 00 is the oldest
    stale_tmp = tmp_path / ".abc.tmp"
    stale_tmp.write_bytes(b"partial")
    os.utime(stale_tmp, (0, 0))
    fresh_tmp = tmp_path / ".def.tmp"  # another process is writing it now
    fresh_tmp.write_bytes(b"partial")
    cache.prune(tmp_path, max_bytes=500)  # 600 bytes held: down to 375
    assert sorted(p.name for p in tmp_path.glob(f"*{cache.SUFFIX}")) == [
        f"{i:02d}{cache.SUFFIX}" for i in (3, 4, 5)
    ]
    assert not stale_tmp.exists() and fresh_tmp.exists()


_BLAS_THREADS = textwrap.dedent(
    """
    import json, threadpoolctl
    from zpm import scenario
    from zpm.nominal import problem
    problem.solve(scenario.load("iss-12a1-yaw90"), "slack")
    info = threadpoolctl.threadpool_info()
    print(json.dumps({i["internal_api"]: i["num_threads"] for i in info}))
    """
)


@pytest.mark.parametrize("variable", [None, "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"])
def test_casadis_blas_runs_on_one_thread_unless_the_user_says(variable: str | None) -> None:
    """After a solve CasADi's BLAS (IPOPT's MUMPS) runs on one thread (docs/nominal.md
    "Threads"); with a thread variable set zpm leaves the threads alone: it does not
    even register its controller for CasADi's library."""
    env = {
        k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")
    }
    if variable is not None:
        env[variable] = "2"
    proc = subprocess.run(
        [sys.executable, "-c", _BLAS_THREADS], capture_output=True, text=True, env=env, check=True
    )
    threads = json.loads(proc.stdout.strip().splitlines()[-1])
    if variable is None:
        assert threads["casadi-openblas"] == 1
    else:
        assert "casadi-openblas" not in threads
