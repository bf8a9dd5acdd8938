"""MPC weights given as numbers (zpm.correction.laws.weight_matrices), as --mpc-q/--mpc-r."""

from __future__ import annotations

import numpy as np
import pytest

from zpm.correction.laws import CorrectionError, WeightCountError, weight_matrices


def test_none_keeps_the_laws_defaults() -> None:
    assert weight_matrices(None, None) == (None, None)
    q, r = weight_matrices((2.0,), None)
    assert r is None
    np.testing.assert_array_equal(q, 2.0 * np.eye(10))


def test_one_number_is_a_multiple_of_the_identity_and_n_numbers_the_diagonal() -> None:
    q, r = weight_matrices(tuple(float(k) for k in range(10)), (3.0,))
    np.testing.assert_array_equal(q, np.diag(np.arange(10.0)))
    np.testing.assert_array_equal(r, 3.0 * np.eye(4))
    _, r = weight_matrices(None, (1.0, 2.0, 3.0, 4.0))
    np.testing.assert_array_equal(r, np.diag([1.0, 2.0, 3.0, 4.0]))


@pytest.mark.parametrize(
    ("q", "r", "name", "size", "count"),
    [((1.0, 2.0), None, "q", 10, 2), (None, (1.0,) * 5, "r", 4, 5)],
)
def test_a_wrong_count_names_the_matrix_its_size_and_the_count(
    q: tuple[float, ...] | None, r: tuple[float, ...] | None, name: str, size: int, count: int
) -> None:
    with pytest.raises(WeightCountError) as err:
        weight_matrices(q, r)
    assert (err.value.name, err.value.size, err.value.count) == (name, size, count)
    assert str(err.value) == (
        f"mpc {name.upper()}: expected one number or {size} diagonal weights, got {count}"
    )


def test_weights_the_law_cannot_use_are_refused() -> None:
    with pytest.raises(CorrectionError, match="positive semidefinite"):
        weight_matrices((-1.0,), None)
    with pytest.raises(CorrectionError, match="positive definite"):
        weight_matrices(None, (0.0,))
