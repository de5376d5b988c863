"""The variability baseline (Calinon et al. 2010): stiff where the demonstrations agree, compliant
where they spread, along each direction of the spread."""

from __future__ import annotations

import numpy as np
import pytest

from vilc.client.learning.variability import stiffness_from_variability

RNG = np.random.default_rng(4)


def _demos(d: int = 6, n: int = 200) -> np.ndarray:
    """Demonstrations that start spread along x (about 5 cm) and converge on the origin; z agrees."""
    u = np.linspace(0.0, 1.0, n)
    return np.stack([np.column_stack([(1 - u) * RNG.normal() * 0.05, (1 - u) * RNG.normal() * 0.01, 0.0 * u])
                     for _ in range(d)])


def test_stiff_where_the_demonstrations_agree_and_compliant_along_their_spread():
    K = stiffness_from_variability(_demos(), 200.0, 2000.0, floor_m=1e-3)
    assert K.shape == (200, 3, 3)
    np.testing.assert_allclose(K, K.transpose(0, 2, 1), atol=1e-9)
    eig = np.linalg.eigvalsh(K)
    assert eig.min() >= 200.0 - 1e-9 and eig.max() <= 2000.0 + 1e-9
    np.testing.assert_allclose(K[-1], 2000.0 * np.eye(3), atol=1e-6)  # converged: stiff on every axis
    assert K[0, 0, 0] < K[0, 1, 1] < 300.0 and K[0, 2, 2] == pytest.approx(2000.0)  # spread along x most
    assert np.all(np.diff(K[:, 2, 2]) == pytest.approx(0.0))  # z never spread
    # the stiffness rises along the path as the spread shrinks
    assert np.all(np.diff(np.trace(K, axis1=1, axis2=2)) >= -1e-6)


def test_its_eigenvectors_follow_a_spread_off_the_axes():
    u = np.linspace(0, 1, 50)
    d = np.array([1.0, 1.0, 0.0]) / np.sqrt(2)
    demos = np.stack([np.outer((1 - u) * s, d) for s in (-0.04, -0.01, 0.02, 0.05)])
    K = stiffness_from_variability(demos, 100.0, 1000.0, floor_m=1e-3)
    assert d @ K[0] @ d == pytest.approx(100.0, abs=1.0)  # compliant along the spread
    n = np.array([1.0, -1.0, 0.0]) / np.sqrt(2)
    assert n @ K[0] @ n == pytest.approx(1000.0, abs=1e-6)  # stiff across it


@pytest.mark.parametrize("positions, k, match", [
    (np.zeros((1, 10, 3)), (100.0, 1000.0), "demonstrations >= 2"),
    (np.zeros((3, 10, 2)), (100.0, 1000.0), "expected"),
    (np.full((3, 10, 3), np.nan), (100.0, 1000.0), "finite"),
    (np.zeros((3, 10, 3)), (1000.0, 100.0), "k_min"),
])
def test_bad_input_is_refused_with_what_is_wrong(positions, k, match):
    with pytest.raises(ValueError, match=match):
        stiffness_from_variability(positions, *k)
