"""The NEES kernel (:func:`insim.analysis.consistency.nees`) against the definition."""

import numpy as np
import pytest

from insim.analysis import consistency


def test_nees_is_e_P_inverse_e(rng):
    """e^T P^-1 e by numpy's LU solve, within 1e-8 relative (both carry rounding of order
    cond(P) eps; measured 4e-10), for 27-state covariances spanning six decades of variance
    (as a navigation error state does), and for a strided block view (the 9 navigation
    states of a stored P)."""
    m, k = 200, 27
    A = rng.normal(size=(m, k, k)) * np.logspace(-3, 0, k)
    P = A @ A.transpose(0, 2, 1) + 1e-6 * np.eye(k)
    e = rng.normal(size=(m, k)) * np.logspace(-3, 0, k)
    want = np.einsum("ki,ki->k", e, np.linalg.solve(P, e[..., None])[..., 0])
    np.testing.assert_allclose(consistency.nees(e, P), want, rtol=1e-8)
    block = P[:, :9, :9]
    want9 = np.einsum("ki,ki->k", e[:, :9], np.linalg.solve(block, e[:, :9, None])[..., 0])
    np.testing.assert_allclose(consistency.nees(e[:, :9], block), want9, rtol=1e-8)


def test_nees_is_nan_where_P_is_not_positive_definite_or_e_not_finite(rng):
    P = np.tile(np.eye(3), (4, 1, 1))
    e = np.ones((4, 3))
    P[1] = 0.0                       # a zero initial covariance
    P[2, 2, 2] = -1.0                # indefinite
    e[3, 0] = np.nan
    out = consistency.nees(e, P)
    assert out[0] == pytest.approx(3.0)
    assert np.isnan(out[1:]).all()


def test_nees_checks_its_shapes():
    with pytest.raises(ValueError, match="must match"):
        consistency.nees(np.ones((2, 3)), np.ones((2, 4, 4)))
