"""The campaign argument checks and store ownership of the library (zpm.campaign), called
directly: the ``campaign`` and ``study`` commands call these same checks."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from zpm import errors, scenario
from zpm.campaign.budget import (
    MAX_RESULT_BYTES,
    check_campaign_budget,
    check_study_budget,
    guidance_updates,
)
from zpm.campaign.perturbations import CampaignError
from zpm.campaign.replacement import (
    REPLACED_PREFIX,
    check_store_is_ours,
    recover_replaced,
    replacing,
)
from zpm.campaign.runner import check_executor_options
from zpm.campaign.store import is_store_entry
from zpm.options import (
    MAX_CONNECT_TIMEOUT_S,
    MAX_SAMPLES,
    ExecutorOptions,
    GuidanceOptions,
    StudySettings,
    check_connect_timeout,
    check_sample_count,
)


@pytest.fixture(scope="module")
def s12() -> scenario.Scenario:
    return scenario.load("iss-12a1-yaw90")


# ---------------------------------------------------------------------------
# arguments


def test_sample_count_names_its_field() -> None:
    check_sample_count(1)
    check_sample_count(MAX_SAMPLES)
    for bad in (0, MAX_SAMPLES + 1, 2.5, True, "3"):
        with pytest.raises(CampaignError, match=r"^samples: must be an integer from 1 to"):
            check_sample_count(bad)
    with pytest.raises(CampaignError, match=r"^window-samples: .* got 0$"):
        check_sample_count(0, "window-samples")


def test_executor_options_refuse_a_scheduler_without_dask_and_workers_with_one() -> None:
    check_executor_options(10, "dask", None, "tcp://h:1", None)
    check_executor_options(10, "local", 2, None, 5)
    with pytest.raises(CampaignError, match="only the dask executor") as err:
        check_executor_options(10, "local", None, "tcp://h:1", None)
    assert err.value.reason == errors.SCHEDULER_NEEDS_DASK
    with pytest.raises(CampaignError, match="started with `dask worker`") as err:
        check_executor_options(10, "dask", 2, "tcp://h:1", None)
    assert err.value.reason == errors.WORKERS_WITH_SCHEDULER
    with pytest.raises(CampaignError, match="^scheduler: give an address"):
        check_executor_options(10, "dask", None, " ", None)
    with pytest.raises(CampaignError, match="^executor: unknown executor"):
        check_executor_options(10, "mpi", None, None, None)
    with pytest.raises(CampaignError, match="^chunk_size: "):
        check_executor_options(10, "local", None, None, 0)


def test_connect_timeout_range() -> None:
    check_connect_timeout(0.5)
    check_connect_timeout(MAX_CONNECT_TIMEOUT_S)
    with pytest.raises(CampaignError, match=r"got 100000$"):
        check_connect_timeout(100000.0)
    for bad in (0.0, -1.0, float("nan"), "10"):
        with pytest.raises(CampaignError, match="^connect_timeout: "):
            check_connect_timeout(bad)


def test_guidance_updates() -> None:
    assert guidance_updates(6000.0, "open", 1000.0) == 0
    assert guidance_updates(6000.0, "noc", None) == 1
    assert guidance_updates(6000.0, "noc", 1000.0) == 6
    assert guidance_updates(6000.0, "noc", 999.0) == 7


def test_campaign_budget_refuses_an_absurd_campaign_unless_forced(s12: scenario.Scenario) -> None:
    reopt, noc = GuidanceOptions("reopt"), GuidanceOptions("noc")
    two = ExecutorOptions(workers=2)
    with pytest.raises(CampaignError, match="GB of results") as err:
        check_campaign_budget(s12, 10_000_000, reopt, two, False)
    assert err.value.reason == errors.FORCE
    assert "--force" not in str(err.value)
    check_campaign_budget(s12, 10_000_000, reopt, two, True)
    check_campaign_budget(s12, 250, noc, ExecutorOptions(), False)
    with pytest.raises(CampaignError, match="days on 2 worker"):  # small, but years to run
        check_campaign_budget(s12, 1_000_000, reopt, two, False)
    # a scheduler's cluster has an unknown size: no run-time estimate
    cluster = ExecutorOptions("dask", scheduler="tcp://h:1")
    check_campaign_budget(s12, 1_000_000, reopt, cluster, False)


def test_study_budget_counts_every_campaign(s12: scenario.Scenario) -> None:
    few = StudySettings(60, 120, modes=("open", "noc"), reopt_samples=None)
    check_study_budget(s12, few, GuidanceOptions(), ExecutorOptions(), False)
    n = MAX_RESULT_BYTES // 10  # few enough for one campaign, too many for 14 of them
    many = StudySettings(n, modes=("open", "noc"), reopt_samples=None)
    two = ExecutorOptions(workers=2)
    with pytest.raises(CampaignError, match=r"the study's 14 campaigns") as err:
        check_study_budget(s12, many, GuidanceOptions(), two, False)
    assert err.value.reason == errors.FORCE
    check_study_budget(s12, many, GuidanceOptions(), two, True)


# ---------------------------------------------------------------------------
# store ownership


def _store(root: Path, *names: str) -> Path:
    store = root / "store"
    store.mkdir(parents=True)
    for name in names:
        (store / name).write_text("x")
    return store


def test_store_entries_are_the_stores_own_files() -> None:
    names = ("manifest.json", "context.npz", "updates.npz", "chunk-000000000-000000250.npz")
    for name in (*names, "updates.pkl"):  # updates.pkl: an older zpm's store, still replaceable
        assert is_store_entry(name), name
    assert is_store_entry(".chunk-000000000-000000250.npz.1a2b.tmp")
    for name in ("notes.txt", "chunk-1-2.npz", "manifest.json.bak", "campaign.json"):
        assert not is_store_entry(name), name


def test_a_store_with_foreign_files_is_not_ours(tmp_path: Path) -> None:
    check_store_is_ours(_store(tmp_path / "a", "manifest.json", "updates.npz"))
    check_store_is_ours(_store(tmp_path / "old", "manifest.json", "updates.pkl"))
    store = _store(tmp_path / "b", "manifest.json", "thesis.pdf")
    with pytest.raises(CampaignError, match="'thesis.pdf'") as err:
        check_store_is_ours(store)
    assert err.value.reason == errors.FOREIGN_STORE
    (tmp_path / "file").write_text("x")
    with pytest.raises(CampaignError, match="not a campaign store directory"):
        check_store_is_ours(tmp_path / "file")
    os.symlink(tmp_path / "a" / "store", tmp_path / "link")
    with pytest.raises(CampaignError, match="not a campaign store directory"):
        check_store_is_ours(tmp_path / "link")


def _old_results(out: Path) -> list[Path]:
    _store(out, "manifest.json")
    (out / "campaign.json").write_text("old")
    return [out / "store", out / "campaign.json", out / "samples.csv"]


def test_replacing_deletes_the_old_results_once_the_run_succeeds(tmp_path: Path) -> None:
    outputs = _old_results(tmp_path)
    with replacing(tmp_path, outputs, replace=True):
        assert not (tmp_path / "campaign.json").exists()  # moved aside for the run
        _store(tmp_path, "manifest.json", "chunk-000000000-000000010.npz")
        (tmp_path / "campaign.json").write_text("new")
    assert (tmp_path / "campaign.json").read_text() == "new"
    assert not list(tmp_path.glob(f"{REPLACED_PREFIX}*"))


def test_replacing_puts_the_old_results_back_when_the_run_computed_nothing(
    tmp_path: Path,
) -> None:
    outputs = _old_results(tmp_path)
    with pytest.raises(RuntimeError, match="scheduler gone"), replacing(tmp_path, outputs, True):
        raise RuntimeError("scheduler gone")
    assert (tmp_path / "campaign.json").read_text() == "old"
    assert (tmp_path / "store" / "manifest.json").is_file()
    assert not list(tmp_path.glob(f"{REPLACED_PREFIX}*"))


def test_replacing_without_replace_moves_nothing(tmp_path: Path) -> None:
    outputs = _old_results(tmp_path)
    with replacing(tmp_path, outputs, replace=False):
        assert (tmp_path / "campaign.json").read_text() == "old"


def test_replacing_refuses_a_foreign_store_before_moving_anything(tmp_path: Path) -> None:
    outputs = _old_results(tmp_path)
    (tmp_path / "store" / "mine.txt").write_text("keep")
    with pytest.raises(CampaignError, match="'mine.txt'"), replacing(tmp_path, outputs, True):
        pytest.fail("the run must not start")
    assert (tmp_path / "campaign.json").read_text() == "old"


def test_recover_replaced_finishes_a_killed_replacing_run(tmp_path: Path) -> None:
    aside = tmp_path / f"{REPLACED_PREFIX}abc"
    aside.mkdir()
    (aside / "campaign.json").write_text("old")  # the killed run wrote no store: restore
    recover_replaced(tmp_path)
    assert (tmp_path / "campaign.json").read_text() == "old"
    assert not aside.exists()
    aside.mkdir()
    (aside / "samples.csv").write_text("old")
    _store(tmp_path, "manifest.json")  # this time it wrote its store: drop the old results
    recover_replaced(tmp_path)
    assert not aside.exists() and not (tmp_path / "samples.csv").exists()
