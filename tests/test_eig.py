"""The compiled small-matrix eigensolver against LAPACK (np.linalg.eigvals)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from squeal.linear.eig import eigvals


def assert_same_spectrum(w, w0, rtol):
    for a, b in zip(w.reshape(-1, w.shape[-1]), w0.reshape(-1, w0.shape[-1])):
        b = list(b)
        scale = max(1.0, np.abs(b).max())
        for z in a:
            k = int(np.argmin(np.abs(np.array(b) - z)))
            assert abs(b[k] - z) <= rtol * scale, (a, b)
            b.pop(k)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 8, 12])
def test_random_matrices(n):
    A = np.random.default_rng(n).standard_normal((300, n, n))
    assert_same_spectrum(eigvals(A), np.linalg.eigvals(A), 1e-11)


def test_structured_matrices():
    eye = np.eye(8)
    jordan = np.diag(np.full(7, 1.0), 1) + 2.0 * eye  # defective: one eigenvalue 2, multiplicity 8
    rot = np.kron(np.eye(4), np.array([[0.0, -3.0], [3.0, 0.0]]))  # +-3i four times
    zero = np.zeros((8, 8))
    graded = np.diag(10.0 ** np.arange(-7, 9, 2.0)) + np.diag(np.ones(7), 1)
    A = np.stack([eye, rot, zero, graded])
    assert_same_spectrum(eigvals(A), np.linalg.eigvals(A), 1e-12)
    # a defective eigenvalue is only determined to ~eps^(1/8) by any backward-stable method
    assert np.max(np.abs(eigvals(jordan[None])[0] - 2.0)) < 1e-1


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(-8, 8))
def test_badly_scaled_matrices(seed, logscale):
    rng = np.random.default_rng(seed)
    D = np.diag(10.0 ** rng.uniform(-abs(logscale), abs(logscale), 8))
    A = D @ rng.standard_normal((8, 8)) @ np.linalg.inv(D)  # similar to a well-scaled matrix
    w = eigvals(A[None])[0]
    assert np.all(np.isfinite(w))
    assert_same_spectrum(w[None], np.linalg.eigvals(A)[None], 1e-7)


@pytest.mark.parametrize("decoupled", [False, True])
@pytest.mark.parametrize("damped", [False, True])
def test_quadratic_eigenproblem_equals_companion_form(decoupled, damped):
    from squeal.linear.eig import quadratic_eigvals

    rng = np.random.default_rng(int(decoupled) * 2 + int(damped))
    p = 200
    m = rng.uniform(0.1, 1.0, (p, 4))
    m[:, 3] = rng.uniform(1e-4, 1e-3, p)  # a rotational inertia, as in the brake model
    K = rng.standard_normal((p, 4, 4)) * 1e7 + np.eye(4) * 1e8
    C = (rng.standard_normal((p, 4, 4)) * 20 + np.eye(4) * 50) if damped else np.zeros((p, 4, 4))
    if decoupled:  # x1 driven but driving nothing, as with Coulomb friction
        K[:, 1:, 0] = 0.0
        C[:, 1:, 0] = 0.0
    J = np.zeros((p, 8, 8))
    J[:, :4, 4:] = np.eye(4)
    J[:, 4:, :4] = -K / m[:, :, None]
    J[:, 4:, 4:] = -C / m[:, :, None]
    w, ok = quadratic_eigvals(m, K, C)
    assert ok.all()
    assert_same_spectrum(w, np.linalg.eigvals(J), 1e-9)
