"""Replacing a previous campaign's outputs: what a run may delete, and how it keeps them until then.

A replacing run (``--force``) moves the old outputs aside and deletes them only once it has
written a store of its own (:func:`replacing`); a run killed in between leaves them in a
``.zpm-replaced-*`` directory, which the next run puts back (:func:`recover_replaced`).  Only
a directory holding nothing but a campaign store's files is ever deleted
(:func:`check_store_is_ours`).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path

from zpm import errors
from zpm.campaign.perturbations import CampaignError
from zpm.campaign.store import is_store_entry

#: Prefix of the directory a replacing run moves the previous outputs into (see :func:`replacing`).
REPLACED_PREFIX = ".zpm-replaced-"


def check_store_is_ours(store: str | os.PathLike[str]) -> None:
    """Refuse (:class:`CampaignError`) to delete ``store`` unless it is a campaign store
    directory with nothing else inside (reason ``errors.FOREIGN_STORE`` for foreign files).
    """
    store = Path(store)
    if store.is_symlink() or not store.is_dir():
        raise CampaignError(f"{store} is not a campaign store directory; remove it yourself")
    foreign = sorted(p.name for p in store.iterdir() if not is_store_entry(p.name))
    if foreign:
        raise CampaignError(
            f"{store} holds files that are not a campaign store's (e.g. {foreign[0]!r})",
            reason=errors.FOREIGN_STORE,
        )


def recover_replaced(out_dir: str | os.PathLike[str]) -> None:
    """Finish what a killed replacing run left: its ``.zpm-replaced-*`` directory.

    As :func:`replacing` does on failure: the previous outputs are put back when that run
    wrote no store of its own, and the directory is removed.  Call it under the output
    lock (:func:`zpm.locking.output_lock`).
    """
    out = Path(out_dir)
    if not out.is_dir():
        return
    for aside in sorted(out.glob(f"{REPLACED_PREFIX}*")):
        if aside.is_symlink() or not aside.is_dir():
            continue
        if not os.path.lexists(out / "store"):
            for p in aside.iterdir():
                if not os.path.lexists(out / p.name):
                    os.replace(p, out / p.name)
        shutil.rmtree(aside, ignore_errors=True)


@contextlib.contextmanager
def replacing(
    out_dir: str | os.PathLike[str], outputs: Sequence[Path], replace: bool
) -> Iterator[None]:
    """With ``replace``, move the previous campaign ``outputs`` of ``out_dir`` aside for a run.

    ``outputs`` are the campaign's result paths in ``out_dir`` (its ``store`` among them;
    :func:`zpm.report.campaign_paths`).  They are deleted once the new campaign has
    written its store, and put back if the run fails before that (e.g. an unreachable
    scheduler): a replacing run never loses the old results to a run that computed
    nothing.  A ``store`` that is not a campaign store (:func:`check_store_is_ours`) is
    refused before anything moves.
    """
    out = Path(out_dir)
    recover_replaced(out)
    old = [p for p in outputs if os.path.lexists(p)] if replace else []
    if not old:
        yield
        return
    store = out / "store"
    if store in old:
        check_store_is_ours(store)
    aside = Path(tempfile.mkdtemp(prefix=REPLACED_PREFIX, dir=out))
    for p in old:
        os.replace(p, aside / p.name)
    try:
        yield
    except BaseException:
        if not os.path.lexists(store):  # the new run wrote nothing to keep: restore
            for p in old:
                if not os.path.lexists(p):
                    os.replace(aside / p.name, p)
        shutil.rmtree(aside, ignore_errors=True)
        raise
    shutil.rmtree(aside, ignore_errors=True)
