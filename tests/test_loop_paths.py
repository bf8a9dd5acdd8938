"""The batched plant's derivative: sample by sample on Python floats (small batches) and on
NumPy arrays (large ones) give the same bits, every branch of the loop included."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from zpm.plant.loop import SMALL_BATCH, batch_derivative, loop_derivative, loop_parameters

J0 = np.array([[2.4e7, 1.0e5, -3.0e5], [1.0e5, 3.9e7, 2.0e4], [-3.0e5, 2.0e4, 5.7e7]])
H_SAT = 1.5e4


def _numpy(x: Any, qc: Any, wc: Any, prm: Any) -> Any:
    return np.array(loop_derivative(x, qc, wc, prm, np.where, np.logical_and, np.sqrt)[0])


@pytest.mark.parametrize("torque_max", [None, 40.0])
@pytest.mark.parametrize("per_sample", [False, True])
def test_small_and_large_batches_give_the_same_bits(
    per_sample: bool, torque_max: float | None
) -> None:
    rng = np.random.default_rng(7)
    n = 2 * SMALL_BATCH + 3
    j = J0[None] * (1.0 + 0.05 * rng.standard_normal((n, 3, 3))) if per_sample else J0
    bias = rng.standard_normal((n, 3)) if per_sample else rng.standard_normal(3)
    x = rng.standard_normal((10, n))
    x[0:3] *= 2e-3
    # |h| on both sides of h_sat (the saturation branch taken and not); q_e0 of either sign
    x[3:6] *= H_SAT * rng.uniform(0.3, 1.5, n) / np.linalg.norm(x[3:6], axis=0)
    x[6:] /= np.linalg.norm(x[6:], axis=0)
    qc = rng.standard_normal((4, n))
    qc /= np.linalg.norm(qc, axis=0)
    wc = 1e-3 * rng.standard_normal((3, n))

    def params(part: slice) -> Any:
        return loop_parameters(
            j[part] if per_sample else j, J0, 1.3e-4, 1.6e-2, 1.15e-3, H_SAT,
            bias[part] if per_sample else bias, torque_max,
        )  # fmt: skip

    every = slice(None)
    reference = _numpy(tuple(x), tuple(qc), tuple(wc), params(every))
    assert np.any(reference[0] != 0.0)
    large = batch_derivative(params(every), n)
    np.testing.assert_array_equal(np.array(large(tuple(x), tuple(qc), tuple(wc))), reference)
    one_q, one_w = tuple(float(c) for c in qc[:, 0]), tuple(float(c) for c in wc[:, 0])
    shared = _numpy(tuple(x), one_q, one_w, params(every))  # one command for the batch
    for part in (slice(0, SMALL_BATCH), slice(5, 7), slice(SMALL_BATCH, 2 * SMALL_BATCH)):
        small = batch_derivative(params(part), part.stop - part.start)
        cut = tuple(x[:, part])
        got = small(cut, tuple(qc[:, part]), tuple(wc[:, part]))
        np.testing.assert_array_equal(np.array(got), reference[:, part])
        np.testing.assert_array_equal(np.array(small(cut, one_q, one_w)), shared[:, part])
        # the commands are split once per command interval: new ones are taken up
        again = small(cut, tuple(qc[:, part][:, ::-1]), tuple(wc[:, part][:, ::-1]))
        flipped = _numpy(
            cut, tuple(qc[:, part][:, ::-1]), tuple(wc[:, part][:, ::-1]), params(part)
        )
        np.testing.assert_array_equal(np.array(again), flipped)
    h = np.linalg.norm(x[3:6], axis=0)
    assert np.any(h >= H_SAT) and np.any(h < H_SAT)
