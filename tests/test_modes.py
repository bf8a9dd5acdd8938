"""The guidance-mode registry (zpm.modes): a mode is one entry, seen everywhere."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from zpm import cli, modes, validation  # cli first: its help texts are written at import
from zpm.correction.guidance import fly_guided
from zpm.correction.updates import FlightSetup, Update


class _Hold:
    """A toy mode's updates: every update keeps the commands in force (no plan)."""

    def update(self, t_c: float, *_: Any) -> tuple[Update, None]:
        return Update(t_c, 0.0, True, "held", None), None


def _hold_single(setup: FlightSetup) -> _Hold:
    assert setup.mode.name == "hold"
    return _Hold()


def _hold_batch(setup: Any) -> tuple[tuple[Any, ...], None]:
    return (), None


HOLD = modes.Mode(
    "hold", "hold (toy)", "keep the commands in force", single=_hold_single, batch=_hold_batch
)


@pytest.fixture
def hold() -> Iterator[modes.Mode]:
    modes.register(HOLD)
    try:
        yield HOLD
    finally:
        modes.unregister("hold")


def test_every_builtin_mode_declares_what_it_needs() -> None:
    assert modes.RECOMMENDED in modes.REGISTRY
    assert modes.names()[0] == modes.OPEN and not modes.get(modes.OPEN).corrects
    for mode in modes.REGISTRY.values():
        assert mode.label and mode.doc
        if mode.corrects:  # both factories import
            assert callable(mode.single_factory()) and callable(mode.batch_factory())
            assert mode.needs_slack
    assert dict(modes.LINEAR_LAWS) == {
        "noc": "noc", "mpc": "mpc", "noc-thesis": "noc", "mpc-thesis": "mpc"
    }  # fmt: skip
    assert list(modes.THESIS_MODES) == ["noc-thesis", "mpc-thesis"]


def test_unknown_and_duplicate_modes_are_refused() -> None:
    with pytest.raises(modes.ModeError, match="unknown mode 'lqr'; use one of open, noc"):
        modes.get("lqr")
    with pytest.raises(modes.ModeError, match="'noc' is already registered"):
        modes.register(modes.get("noc"))


def test_a_registered_mode_is_in_the_cli_the_labels_and_the_study(
    hold: modes.Mode, capsys: pytest.CaptureFixture[str]
) -> None:
    from zpm.study import GUIDANCE_MODES

    assert cli.run(["simulate", "--help"]) == 0
    assert "|mpc-thesis|hold]" in capsys.readouterr().out.replace("\n", "").replace(" ", "")
    assert modes.LABELS["hold"] == "hold (toy)" and "hold" in GUIDANCE_MODES
    assert validation.check_modes(("open", "hold")) == ("open", "hold")
    modes.unregister("hold")
    assert "hold" not in modes.GUIDANCE and "hold" not in modes.LABELS
    with pytest.raises(validation.ValidationError, match="modes: expected distinct modes"):
        validation.check_modes(("open", "hold"))
    modes.register(HOLD)


def test_a_registered_mode_flies_through_its_factories(
    hold: modes.Mode, iss12: Any, nominal12_s: Any
) -> None:
    from zpm.campaign.runner import build_context

    held = fly_guided(iss12, nominal12_s, "hold", 1000.0)
    open_loop = fly_guided(iss12, nominal12_s, "open")
    assert [u.message for u in held.updates] == ["held"] * len(held.updates)
    assert len(held.updates) == int(np.ceil(iss12.duration / 1000.0 - 1e-9))
    # the same commands, integrated in pieces between the updates
    assert held.flight.peak_momentum == pytest.approx(open_loop.flight.peak_momentum, rel=1e-6)
    np.testing.assert_allclose(held.flight.final_state, open_loop.flight.final_state, atol=1e-6)
    ctx = build_context(iss12, nominal12_s, "attitude", 0, guidance="hold")
    assert ctx.guidance == "hold" and ctx.updates == () and ctx.update_interval_s == 1000.0


def test_the_docs_table_is_the_registry() -> None:
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "corrections.md").read_text()
    assert modes.markdown_table() in text
