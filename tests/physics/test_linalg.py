"""cmgphysics.linalg (the plain-float linear algebra of the per-step paths) against numpy."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from hypothesis.extra.numpy import arrays

from cmgphysics import linalg, measures
from cmgphysics.kinematics import planar_arm, pyramid

PROPS = settings(max_examples=200, deadline=None)
entries = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False)


def matrices(rows, cols):
    return arrays(float, (rows, cols), elements=entries)


@PROPS
@given(st.sampled_from([(2, 3), (3, 4), (3, 5), (3, 3)]).flatmap(lambda s: matrices(*s)))
def test_gram_matvec_and_transpose_product(J):
    x = np.arange(1.0, J.shape[1] + 1)
    y = np.arange(1.0, J.shape[0] + 1)
    np.testing.assert_allclose(linalg.gram(J.tolist()), J @ J.T, rtol=1e-12, atol=1e-10)
    np.testing.assert_allclose(linalg.matvec(J.tolist(), x.tolist()), J @ x, rtol=1e-12, atol=1e-10)
    np.testing.assert_allclose(linalg.tmatvec(J.tolist(), y.tolist()), J.T @ y, rtol=1e-12, atol=1e-10)


@PROPS
@given(st.sampled_from([1, 2, 3, 4]).flatmap(lambda k: matrices(k, k)))
def test_det_adjugate_and_solve(M):
    k = M.shape[0]
    scale = max(1.0, float(np.max(np.abs(M)))) ** k
    assert linalg.det(M.tolist()) == pytest.approx(np.linalg.det(M), abs=1e-9 * scale)
    if k <= 3:
        adj = np.array(linalg.adjugate(M.tolist()))
        np.testing.assert_allclose(adj @ M, linalg.det(M.tolist()) * np.eye(k), atol=1e-9 * scale)
    if abs(np.linalg.det(M)) > 1e-3 * scale and np.linalg.cond(M) < 1e6:
        b = np.linspace(-1.0, 2.0, k)
        x = np.array(linalg.solve(M.tolist(), b.tolist()))
        residual_scale = max(1.0, float(np.max(np.abs(M)))) * max(1.0, float(np.max(np.abs(x))))
        np.testing.assert_allclose(M @ x, b, atol=1e-8 * residual_scale)


def test_solve_refuses_an_exactly_singular_matrix():
    with pytest.raises(np.linalg.LinAlgError):
        linalg.solve([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 1.0, 1.0]], [1.0, 2.0, 3.0])


@PROPS
@given(st.sampled_from([(2, 3), (3, 4)]).flatmap(lambda s: matrices(*s)))
def test_null_vector_is_the_generalized_cross_product(J):
    N = np.array(linalg.null_vector(J.tolist()))
    np.testing.assert_allclose(N, measures.null_vector(J), rtol=1e-9, atol=1e-9 * max(1.0, np.max(np.abs(J))) ** 3)
    np.testing.assert_allclose(J @ N, 0.0, atol=1e-8 * max(1.0, np.max(np.abs(J))) ** 4)


def test_null_vector_needs_one_degree_of_redundancy():
    with pytest.raises(ValueError, match="n = m \\+ 1"):
        linalg.null_vector(np.ones((3, 5)).tolist())


@PROPS
@given(arrays(float, 4, elements=st.floats(-7.0, 7.0)), st.sampled_from(["pyramid", "unequal", "arm"]))
def test_momentum_jacobian_is_momentum_and_jacobian(sigma, which):
    arr = {"pyramid": pyramid(1.0), "unequal": pyramid([1.0, 1.3, 0.7, 1.1], 48.0),
           "arm": planar_arm([1.0, 0.6, 0.8, 0.3])}[which]
    h, J = arr.momentum_jacobian(sigma.tolist())
    np.testing.assert_allclose(h, arr.momentum(sigma), atol=1e-14)
    np.testing.assert_allclose(J, arr.jacobian(sigma), atol=1e-14)


# --------------------------------------------------------------------------- symmetric_eigen
# numpy's eigh is LAPACK's, whose last bits depend on the CPU's kernels: the comparisons are to a stated
# tolerance.  EPS_FACTOR eps |A| bounds the eigenvalue error of any backward-stable solver (Jacobi's and
# LAPACK's both are, Golub and Van Loan 8.5), and EPS_FACTOR eps |A| / gap that of an eigenvector's
# projector u u^T, gap the distance to the nearest other eigenvalue.
EPS_FACTOR = 16.0
EPS = np.finfo(float).eps


def check_eigen(A: np.ndarray):
    """symmetric_eigen(A) against numpy's eigh and on its own terms (residual, orthonormal vectors,
    eigenvalues largest first)."""
    d, V = linalg.symmetric_eigen(A.tolist())
    d, V = np.array(d), np.array(V).T           # V's columns the vectors
    m = A.shape[0]
    scale = max(float(np.max(np.abs(A))), np.finfo(float).tiny)
    tol = EPS_FACTOR * EPS * scale * m
    assert list(d) == sorted(d, reverse=True)
    ev, W = np.linalg.eigh(A)
    ev, W = ev[::-1], W[:, ::-1]
    np.testing.assert_allclose(d, ev, rtol=0, atol=tol)
    np.testing.assert_allclose(A @ V, V * d, rtol=0, atol=tol)
    np.testing.assert_allclose(V.T @ V, np.eye(m), rtol=0, atol=EPS_FACTOR * EPS * m)
    for j in range(m):
        gap = min((abs(ev[j] - ev[k]) for k in range(m) if k != j), default=np.inf)
        if gap > 1e-8 * scale:      # a simple eigenvalue: its vector is determined up to its sign
            np.testing.assert_allclose(np.outer(V[:, j], V[:, j]), np.outer(W[:, j], W[:, j]), rtol=0,
                                       atol=tol / gap + EPS_FACTOR * EPS)
    return d, V


@PROPS
@given(st.sampled_from([(2, 2), (2, 4), (3, 3), (3, 4), (3, 6)]).flatmap(lambda s: matrices(*s)))
def test_symmetric_eigen_of_random_gram_matrices_is_numpys(F):
    check_eigen(F @ F.T)            # symmetric positive semi-definite, as SDA's and DSEA's F F^T


@PROPS
@given(st.sampled_from([2, 3]).flatmap(lambda k: matrices(k, k)))
def test_symmetric_eigen_of_random_symmetric_matrices_is_numpys(M):
    check_eigen(M + M.T)            # indefinite too


@pytest.mark.parametrize("A", [
    np.zeros((3, 3)), np.zeros((2, 2)), np.eye(3), 2.5 * np.eye(2),
    np.ones((3, 3)),                                            # rank 1: 3, 0, 0
    np.outer([1.0, -2.0, 0.5], [1.0, -2.0, 0.5]),               # rank 1, not along the axes
    np.diag([1.0, 1.0, 1e-300]), np.diag([3.0, 1.0, 2.0]),      # already diagonal, unsorted
    np.diag([1.0, 1.0 + 1e-15, 1.0 - 1e-15]),                   # near-repeated on the diagonal
    np.array([[2.0, 1e-16, 0.0], [1e-16, 2.0, 1e-16], [0.0, 1e-16, 2.0]]),
    np.array([[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 2.0]]),                # 2, 2, 0: a double root
    np.array([[2.0, -1.0, -1.0], [-1.0, 2.0, -1.0], [-1.0, -1.0, 2.0]]),          # 3, 3, 0
    np.array([[1e-20, 0.0], [0.0, 1e20]]), np.array([[1.0, 1e-8], [1e-8, 1.0]]),
], ids=lambda A: None)
def test_symmetric_eigen_of_special_matrices(A):
    d, V = check_eigen(A)
    if not A.any():
        assert d.tolist() == [0.0] * A.shape[0] and V.tolist() == np.eye(A.shape[0]).tolist()


def near_repeated(k: int, which: int) -> np.ndarray:
    """A random rotation of diag(1, 1 + 10^-k, 0.3) (which = 0) or diag(1, 0.3, 0.3 + 10^-k) (which = 1)."""
    rng = np.random.default_rng(k + 100 * which)
    Q = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    d = [1.0, 1.0 + 10.0 ** -k, 0.3] if which == 0 else [1.0, 0.3, 0.3 + 10.0 ** -k]
    return (Q * d) @ Q.T


@pytest.mark.parametrize("k", [2, 6, 10, 14, 16])
@pytest.mark.parametrize("which", [0, 1])
def test_symmetric_eigen_near_repeated_eigenvalues(k, which):
    check_eigen(near_repeated(k, which))


def pyramid_singular_grams():
    """J of the pyramid at singular configurations (singularity.singular_angles): the external saturation
    (all signs +) and internal singularities for u along the axes and off them."""
    from cmgphysics.singularity import classify, singular_angles
    arr = pyramid(1.0)
    out = {}
    for u in ([0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.3, -0.5, 0.8]):
        u = np.asarray(u) / np.linalg.norm(u)
        for eps in ([1, 1, 1, 1], [1, 1, 1, -1], [1, -1, 1, 1], [-1, 1, 1, -1]):
            sigma = singular_angles(arr, u, eps)
            out[f"u={u.round(2).tolist()} eps={eps} {classify(arr, sigma).kind}"] = arr.jacobian(sigma)
    return out


@pytest.mark.parametrize("name", sorted(pyramid_singular_grams()))
def test_symmetric_eigen_at_the_singular_configurations_of_the_pyramid(name):
    F = pyramid_singular_grams()[name]
    d, V = check_eigen(F @ F.T)
    assert abs(d[-1]) <= EPS_FACTOR * EPS * 3 * np.max(np.abs(F @ F.T))       # rank 2 or less
    np.testing.assert_allclose(np.abs(V[:, -1] @ np.linalg.svd(F)[0][:, -1]), 1.0, atol=1e-7)


def test_symmetric_eigen_at_zero_momentum_of_the_pyramid():
    # sigma = 0: F F^T = diag(2 c^2, 2 c^2, 4 s^2) rotated, a double eigenvalue (c, s of the skew angle)
    F = pyramid(1.0).jacobian(np.zeros(4))
    d, _ = check_eigen(F @ F.T)
    assert d[1] - d[2] <= EPS_FACTOR * EPS * 3 * d[0] and d[0] - d[1] > 1.0


def test_symmetric_eigen_of_the_planar_arm():
    J = planar_arm([1.0, 0.6, 0.8, 0.3]).jacobian(np.array([0.2, -0.4, 1.1, 0.0]))
    check_eigen(J @ J.T)
    check_eigen(planar_arm([1.0, 1.0]).jacobian(np.zeros(2)) @ planar_arm([1.0, 1.0]).jacobian(np.zeros(2)).T)
