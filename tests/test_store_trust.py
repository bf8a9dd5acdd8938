"""What a campaign store reads back is data, never code (issue 17).

A store is a directory anyone with write access can edit, and its manifest's SHA-256
protects nothing (a tamperer rewrites it too).  So ``--resume`` must never unpickle
anything: the guidance updates are rebuilt by zpm's own code and only their numbers are
read, from ``.npz`` members whose names, dtypes and shapes are checked from their
headers.  Each planted payload below is first shown to be live (loading it the unsafe
way creates the marker file); the resume then refuses the store and the marker never
appears.
"""

from __future__ import annotations

import dataclasses
import errno
import hashlib
import io
import json
import os
import pickle
import shutil
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from helpers import ISS12, assert_clean_stderr, assert_one_line_error, zpm_here

from zpm import errors
from zpm.campaign.evaluate import CampaignContext, evaluate
from zpm.campaign.identity import (
    CONTEXT_NAME,
    LAYOUT_ARRAY,
    LEGACY_UPDATES_NAME,
    MANIFEST_NAME,
    STORE_VERSION,
    UPDATE_RTOL,
    UPDATES_NAME,
    StoredUpdates,
    StoreFileError,
    first_difference,
    flatten_updates,
    load_arrays,
    substitute_updates,
)
from zpm.campaign.perturbations import CampaignError
from zpm.campaign.runner import build_context, run_campaign
from zpm.campaign.store import ChunkStore, chunk_name
from zpm.files import atomic_write
from zpm.outputs import WriteError


class _Payload:
    """Unpickling it creates ``marker`` (what a crafted store would do with a shell)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[Any, tuple[str]]:
        return os.system, (f"touch {self.marker}",)


@pytest.fixture(scope="module")
def noc(iss12: Any, nominal12_s: Any) -> CampaignContext:
    return build_context(iss12, nominal12_s, "attitude", 0, guidance="noc")


def _store(ctx: CampaignContext, root: Path, samples: int = 10) -> Path:
    ChunkStore.open(root, ctx, samples, resume=False).create()
    return root


def _resume_error(ctx: CampaignContext, root: Path, samples: int = 10) -> CampaignError:
    with pytest.raises(CampaignError) as err:
        ChunkStore.open(root, ctx, samples, resume=True)
    msg = str(err.value)
    assert msg.startswith("resume: ") and "\n" not in msg, msg
    return err.value


def _members(file: Path) -> dict[str, np.ndarray]:
    with np.load(file, allow_pickle=False) as data:
        return {name: data[name] for name in data.files}


def _write_npz(file: Path, members: dict[str, Any]) -> None:
    """``members`` as an ``.npz``, object arrays pickled into it (what an attacker writes)."""
    buf = io.BytesIO()
    np.savez(buf, allow_pickle=True, **members)
    file.write_bytes(buf.getvalue())


def _fix_digest(root: Path, key: str, value: object) -> None:
    """Rewrite one manifest entry, as anyone who can write the store can."""
    manifest = json.loads((root / MANIFEST_NAME).read_text())
    manifest[key] = value
    (root / MANIFEST_NAME).write_text(json.dumps(manifest, indent=2))


def _layout(file: Path) -> list[list[Any]]:
    layout: list[list[Any]] = json.loads(str(_members(file)[LAYOUT_ARRAY][()]))
    return layout


# ---------------------------------------------------------------------------
# planted code: refused, never run


def test_a_pickle_where_the_old_updates_lived_never_runs(
    noc: CampaignContext, tmp_path: Path
) -> None:
    root = _store(noc, tmp_path / "store")
    marker = tmp_path / "ran"
    data = pickle.dumps((_Payload(marker),))
    pickle.loads(data)  # the payload is live: loading it the unsafe way runs it
    assert marker.exists()
    marker.unlink()

    (root / LEGACY_UPDATES_NAME).write_bytes(data)
    _fix_digest(root, "updates_sha256", hashlib.sha256(data).hexdigest())
    err = _resume_error(noc, root)
    assert "store of an older zpm" in str(err) and LEGACY_UPDATES_NAME in str(err)
    assert err.reason == errors.EXISTS  # the CLI: --force replaces it, or another --out
    (root / UPDATES_NAME).unlink()  # exactly where the old store kept it
    err = _resume_error(noc, root)
    assert "store of an older zpm" in str(err)
    assert not marker.exists()


def test_a_store_of_another_version_is_refused(noc: CampaignContext, tmp_path: Path) -> None:
    for version, age in ((1, "an older"), (STORE_VERSION + 1, "a newer"), (True, "an older")):
        root = _store(noc, tmp_path / f"v{version}")
        _fix_digest(root, "version", version)
        err = _resume_error(noc, root)
        assert f"store of {age} zpm (store version {version!r}" in str(err)
        assert err.reason == errors.EXISTS


def test_an_object_array_inside_the_updates_never_runs(
    noc: CampaignContext, tmp_path: Path
) -> None:
    marker = tmp_path / "ran"
    evil = np.array([_Payload(marker)], dtype=object)
    for name in ("update0.gain", LAYOUT_ARRAY):  # a number array, and the layout itself
        root = _store(noc, tmp_path / name)
        members = _members(root / UPDATES_NAME)
        members[name] = evil
        _write_npz(root / UPDATES_NAME, members)
        with np.load(root / UPDATES_NAME, allow_pickle=True) as data:
            data[name]  # live payload
        assert marker.exists()
        marker.unlink()

        err = _resume_error(noc, root)
        assert str(err) == (
            f"resume: {root / UPDATES_NAME} array {name!r} holds Python objects, not numbers"
        )
        assert err.reason == errors.ANOTHER_OUT
        assert not marker.exists()


def test_an_object_array_in_the_context_or_a_chunk_never_runs(
    noc: CampaignContext, tmp_path: Path
) -> None:
    marker = tmp_path / "ran"
    evil = np.array([_Payload(marker)], dtype=object)
    root = _store(noc, tmp_path / "store")
    members = _members(root / CONTEXT_NAME)
    members["x0"] = evil
    _write_npz(root / CONTEXT_NAME, members)
    err = _resume_error(noc, root)
    assert "array 'x0' holds Python objects" in str(err) and CONTEXT_NAME in str(err)

    # A chunk is only ever "finished or not": a tampered one is recomputed, never loaded.
    root = _store(noc, tmp_path / "chunks")
    store = ChunkStore.open(root, noc, 10, resume=True)
    store.write_chunk(0, 2, evaluate(noc, range(2)))
    chunk = root / chunk_name(0, 2)
    members = _members(chunk)
    members["peak_momentum"] = evil
    _write_npz(chunk, members)
    assert store.finished() == ([], 1)
    assert not chunk.exists()
    assert not marker.exists()


@pytest.mark.parametrize(
    ("tamper", "expected"),
    [
        (lambda m: m.update({"update0.gain": m["update0.gain"][:, :-1]}),
         "array 'update0.gain' has shape (10, 4199), expected (10, 4200)"),
        (lambda m: m.update({"update0.gain": m["update0.gain"].astype(np.float32)}),
         "array 'update0.gain' is float32, expected float64"),
        (lambda m: m.update({"update3.h_gain": m["update3.h_gain"].astype(np.int64)}),
         "array 'update3.h_gain' is int64, expected float64"),
        (lambda m: m.pop("update5.x_star_c"), "has no array 'update5.x_star_c'"),
        (lambda m: m.update({"update9.gain": np.zeros(3)}),
         "holds an array 'update9.gain' this campaign does not have"),
    ],
    ids=["shape", "dtype", "int", "missing", "extra"],
)  # fmt: skip
def test_a_tampered_updates_file_is_refused_naming_the_array(
    noc: CampaignContext, tmp_path: Path, tamper: Any, expected: str
) -> None:
    root = _store(noc, tmp_path / "store")
    members = _members(root / UPDATES_NAME)
    tamper(members)
    _write_npz(root / UPDATES_NAME, members)
    err = _resume_error(noc, root)
    assert str(err) == f"resume: {root / UPDATES_NAME} {expected}"
    assert err.reason == errors.ANOTHER_OUT


def test_a_tampered_layout_is_compared_with_the_rebuilt_updates(
    noc: CampaignContext, tmp_path: Path
) -> None:
    root = _store(noc, tmp_path / "store")
    members = _members(root / UPDATES_NAME)
    layout = _layout(root / UPDATES_NAME)
    entry = next(e for e in layout if e[0] == "update2")
    entry[2] = "os.system"  # another type: the layout names it, zpm never imports it
    members[LAYOUT_ARRAY] = np.array(json.dumps(layout))
    _write_npz(root / UPDATES_NAME, members)
    err = _resume_error(noc, root)
    assert str(err).startswith("resume: update2 differs from the stored campaign")
    assert err.reason == errors.SETTINGS_DIFFER

    for text, problem in (("[" * 100_000, "is not JSON"), ('{"a": 1}', "is not a layout")):
        members[LAYOUT_ARRAY] = np.array(text)
        _write_npz(root / UPDATES_NAME, members)
        assert problem in str(_resume_error(noc, root))


def test_tampered_numbers_are_refused_beyond_the_rounding_of_a_rebuild(
    noc: CampaignContext, tmp_path: Path
) -> None:
    """Numbers are only read as numbers: the most a tamperer (who also rewrites the
    manifest) can change is a gain within UPDATE_RTOL of the one zpm rebuilds."""
    for scale, accepted in ((1 + 0.1 * UPDATE_RTOL, True), (1 + 10 * UPDATE_RTOL, False)):
        root = _store(noc, tmp_path / str(scale))
        members = _members(root / UPDATES_NAME)
        members["update1.gain"] = members["update1.gain"] * scale
        _write_npz(root / UPDATES_NAME, members)
        arrays = {k: v for k, v in members.items() if k != LAYOUT_ARRAY}
        digest = StoredUpdates(_layout(root / UPDATES_NAME), arrays).digest()
        assert "does not match manifest.json (corrupt?)" in str(_resume_error(noc, root))
        _fix_digest(root, "updates_sha256", digest)  # the tamperer's manifest
        if accepted:
            store = ChunkStore.open(root, noc, 10, resume=True)
            flown = flatten_updates(store.context(noc).updates).arrays["update1.gain"]
            assert np.array_equal(flown, members["update1.gain"])
        else:
            msg = str(_resume_error(noc, root))
            assert msg.startswith("resume: update1.gain differs from the stored campaign")


def test_a_foreign_file_or_a_damaged_manifest_is_refused(
    noc: CampaignContext, tmp_path: Path
) -> None:
    root = _store(noc, tmp_path / "store")
    (root / "notes.txt").write_text("x")
    err = _resume_error(noc, root)
    assert "'notes.txt', which is not a file of this zpm's campaign store" in str(err)
    assert err.reason == errors.FOREIGN_STORE
    (root / "notes.txt").unlink()
    (root / MANIFEST_NAME).write_text("[" * 100_000)  # deeper than json can parse
    assert "cannot read" in str(_resume_error(noc, root))
    (root / MANIFEST_NAME).write_text("{}")
    assert "is not a campaign manifest" in str(_resume_error(noc, root))


def test_the_store_holds_no_pickle(noc: CampaignContext, tmp_path: Path) -> None:
    root = _store(noc, tmp_path / "store")
    for file in root.iterdir():
        if file.suffix == ".npz":
            with zipfile.ZipFile(file) as zf:
                for member in zf.namelist():
                    header = zf.open(member).read(256)
                    assert b"'O'" not in header and b"|O" not in header, (file, member)
            _members(file)  # loads without allow_pickle


def test_the_checked_reader_reads_exactly_what_numpy_wrote(tmp_path: Path) -> None:
    arrays = {
        "f": np.asfortranarray(np.arange(12.0).reshape(3, 4)),
        "text": np.array("héllo"),
        "x": np.array(3.5),
        "i": np.arange(5, dtype=np.int32),
    }
    file = tmp_path / "a.npz"
    np.savez(file, allow_pickle=False, **arrays)
    specs = {k: (v.dtype, v.shape) for k, v in arrays.items()}
    got = load_arrays(file, {**specs, "text": ("U", ())})
    for name, arr in arrays.items():
        assert got[name].dtype == arr.dtype and np.array_equal(got[name], arr), name
        assert got[name].flags.writeable and got[name].flags.owndata, name
    assert got["f"].flags.f_contiguous

    whole = file.read_bytes()
    with zipfile.ZipFile(file) as zf:
        header = zf.read("i.npy")[:-4]  # one int32 short
    with zipfile.ZipFile(file, "w") as zf:
        zf.writestr("i.npy", header)
    with pytest.raises(StoreFileError, match=r"^array 'i' is truncated$"):
        load_arrays(file, {"i": specs["i"]})
    with zipfile.ZipFile(file, "w") as zf:
        zf.writestr("notes.txt", "x")
    with pytest.raises(StoreFileError, match=r"^holds 'notes.txt', which is not one NumPy array"):
        load_arrays(file, {})
    file.write_bytes(whole[: len(whole) // 2])
    with pytest.raises(StoreFileError, match=r"^cannot be read \(BadZipFile\)$"):
        load_arrays(file, specs)


# ---------------------------------------------------------------------------
# the numbers flown on resume are the stored ones


@pytest.mark.parametrize("guidance", ["noc", "bounded"])
def test_a_resume_flies_the_stored_numbers_not_the_rebuilt_ones(
    iss12: Any, nominal12_s: Any, tmp_path: Path, guidance: str
) -> None:
    ctx = build_context(iss12, nominal12_s, "attitude", 0, guidance=guidance)
    root = _store(ctx, tmp_path / "store")
    first = flatten_updates(ctx.updates)
    # a rebuild in another process: every gain a few ulps off (the commands' times exact)
    nudged = {
        k: v * (1 + 1e-12) if v.dtype.kind == "f" and v.size > 1 and "times" not in k else v
        for k, v in first.arrays.items()
    }
    rebuilt = substitute_updates(ctx.updates, nudged)
    assert first_difference(first, flatten_updates(rebuilt)) is None  # within UPDATE_RTOL
    assert flatten_updates(ctx.updates).arrays.keys() == first.arrays.keys()
    for name, arr in flatten_updates(ctx.updates).arrays.items():  # not changed in place
        assert np.array_equal(arr, first.arrays[name]), name

    other = dataclasses.replace(ctx, updates=rebuilt)
    store = ChunkStore.open(root, other, 10, resume=True)
    flown = flatten_updates(store.context(other).updates)
    for name, arr in first.arrays.items():
        assert (
            arr.dtype == flown.arrays[name].dtype and arr.tobytes() == flown.arrays[name].tobytes()
        ), name

    idx = [0, 7]
    want, got = evaluate(ctx, idx), evaluate(store.context(other), idx)
    for name in want:
        assert np.array_equal(want[name], got[name], equal_nan=True), name
    nudged_run = evaluate(other, idx)  # the nudge matters: flying the rebuild differs
    assert not all(np.array_equal(want[k], nudged_run[k], equal_nan=True) for k in want)


# ---------------------------------------------------------------------------
# the command line: exit 2, one line, nothing run


def test_crafted_stores_are_refused_on_the_command_line(tmp_path: Path) -> None:
    args = ("campaign", ISS12, "--factor", "attitude", "--guidance", "noc", "--samples", "10",
            "--workers", "1")  # fmt: skip
    # the first run in this process too: the refusals below are the store's reading rules,
    # whichever process wrote it (a fresh process for it cost 2.5 s: 5.9 s -> 3.4 s)
    first = zpm_here(*args, "--out", tmp_path / "c", cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    store = tmp_path / "c" / "store"
    assert (store / UPDATES_NAME).is_file() and not (store / LEGACY_UPDATES_NAME).exists()
    marker = tmp_path / "ran"

    old = tmp_path / "old"
    shutil.copytree(tmp_path / "c", old)
    data = pickle.dumps((_Payload(marker),))
    (old / "store" / UPDATES_NAME).unlink()
    (old / "store" / LEGACY_UPDATES_NAME).write_bytes(data)
    _fix_digest(old / "store", "updates_sha256", hashlib.sha256(data).hexdigest())
    proc = zpm_here(*args, "--resume", "--out", old, cwd=tmp_path)
    line = assert_one_line_error(proc, 2)
    assert "store of an older zpm" in line and "pass --force to overwrite" in line

    npz = tmp_path / "npz"
    shutil.copytree(tmp_path / "c", npz)
    members = _members(npz / "store" / UPDATES_NAME)
    members["update0.gain"] = np.array([_Payload(marker)], dtype=object)
    _write_npz(npz / "store" / UPDATES_NAME, members)
    proc = zpm_here(*args, "--resume", "--out", npz, cwd=tmp_path)
    assert "array 'update0.gain' holds Python objects" in assert_one_line_error(proc, 2)
    assert not marker.exists()

    # --force replaces the old store (its updates.pkl is a store file, never read)
    again = zpm_here(*args, "--force", "--out", old, cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    assert not (old / "store" / LEGACY_UPDATES_NAME).exists()
    assert not marker.exists()


# ---------------------------------------------------------------------------
# writes that fail name their file


def test_a_full_disk_names_the_file_and_leaves_no_temporary(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from zpm import files

    def full(fd: int) -> None:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", full)
    target = tmp_path / "chunk.npz"
    with pytest.raises(WriteError) as err:
        atomic_write(target, lambda f: f.write(b"x" * 100))
    assert str(err.value) == f"cannot write {target}: No space left on device"
    assert err.value.errno == errno.ENOSPC and err.value.path == target
    with pytest.raises(OSError, match=r"^cannot write .*report\.md: No space left on device$"):
        files.atomic_write_text(tmp_path / "report.md", "text")
    assert list(tmp_path.iterdir()) == []  # no temporary left behind


def test_a_full_disk_in_a_campaign_is_one_line_on_the_command_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from zpm import cli
    from zpm.campaign import store

    real = store.atomic_write

    def full_disk(path: Path, write: Any, text: bool = False) -> None:
        if Path(path).name.startswith("chunk-"):

            def fail(f: Any) -> None:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

            return real(path, fail, text)
        return real(path, write, text)

    monkeypatch.setattr(store, "atomic_write", full_disk)
    out = tmp_path / "c"
    code = cli.run(["campaign", ISS12, "--factor", "attitude", "--samples", "5", "--workers",
                    "1", "--out", str(out)])  # fmt: skip
    err = capsys.readouterr().err
    assert_clean_stderr(err)
    assert code == 2
    lines = err.strip().splitlines()
    assert lines[-1] == (
        f"zpm: error: cannot write {out / 'store' / chunk_name(0, 5)}: No space left on device"
    )
    assert not list((out / "store").glob(".*.tmp"))


def test_campaigns_resume_from_the_new_store(iss12: Any, nominal12_z: Any, tmp_path: Path) -> None:
    """An open-loop store has no updates file; it resumes and computes nothing more."""
    ctx = build_context(iss12, nominal12_z, "attitude", 0)
    first = run_campaign(ctx, 12, tmp_path / "c", workers=1, progress=False)
    assert not (tmp_path / "c" / "store" / UPDATES_NAME).exists()
    again = run_campaign(ctx, 12, tmp_path / "c", workers=1, resume=True, progress=False)
    assert again.chunks_computed == 0
    for name, col in first.columns.items():
        np.testing.assert_array_equal(col, again.columns[name], err_msg=name)
