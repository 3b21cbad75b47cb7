"""Plain-float linear algebra for the small matrices of one configuration.

A steering law works on one 3 x n Jacobian at a time.  For matrices that small,
numpy's per-call overhead (a few microseconds for ``np.linalg.solve``, ``det`` or
``norm``, most of it argument checking) is far larger than the arithmetic, so
the steering laws and the FMUs' per-step paths use these functions on lists:
a matrix is a list of rows, a vector a list of floats.  bench/kernels.py
measures the difference.

Closed forms cover m <= 3 (the CMG array's 3 rows, the planar arm's 2); larger
square matrices fall back to numpy.  What is sized by the number of gimbals n is
written as sums over the columns, for any n (``gram``, ``matvec``, ``tmatvec``;
RotorArray.momentum_jacobian likewise), except ``null_vector``: the generalized
cross product exists for n = m + 1 only (written out for 3 x 4, minors otherwise)
and refuses other shapes; with more null directions the steering laws use numpy
(an SVD basis, or the projector I - J+ J).  ``solve`` uses the adjugate (Cramer's
rule), which for 3 x 3 systems is as accurate as an LU solve away from
singularity and raises :class:`numpy.linalg.LinAlgError` at an exactly singular
matrix, as ``numpy.linalg.solve`` does.  The extended Jacobian of law 3 (4 x 4 on the CMG pyramid) is
solved by Gaussian elimination (:func:`solve_det`) and its condition number taken from
:func:`singular_values` (one-sided Jacobi), written with explicit loops that the compiled kernels repeat.
The eigen-decomposition of a symmetric 2 x 2 or 3 x 3 matrix (SDA's and DSEA's F F^T) is
:func:`symmetric_eigen` (cyclic Jacobi rotations), also repeated by the compiled kernels, where numpy's
LAPACK ``eigh`` would give last bits that differ between CPUs.
"""
from __future__ import annotations

import math
from operator import mul

import numpy as np

Matrix = list[list[float]]
Vector = list[float]


def gram(J: Matrix) -> Matrix:
    """J J^T."""
    if len(J) == 3:     # symmetric: six products of rows
        r0, r1, r2 = J
        a, b, c = sum(map(mul, r0, r0)), sum(map(mul, r0, r1)), sum(map(mul, r0, r2))
        d, e, f = sum(map(mul, r1, r1)), sum(map(mul, r1, r2)), sum(map(mul, r2, r2))
        return [[a, b, c], [b, d, e], [c, e, f]]
    return [[sum(map(mul, ri, rj)) for rj in J] for ri in J]


def matvec(A: Matrix, x: Vector) -> Vector:
    """A x."""
    return [sum(map(mul, row, x)) for row in A]


def tmatvec(A: Matrix, y: Vector) -> Vector:
    """A^T y."""
    out = [0.0] * len(A[0])
    for row, yi in zip(A, y):
        for k, a in enumerate(row):
            out[k] += a * yi
    return out


def norm(x: Vector) -> float:
    """Euclidean norm: the squares of x / max|x_i| summed in order, so that none overflows or underflows;
    inf if an element is infinite, else NaN if one is NaN.  (Not math.hypot, whose algorithm differs
    between CPython versions: the FMUs' compiled kernels, fmus/native/kernels.c, repeat these operations.)"""
    big, nan = 0.0, False
    for v in x:
        a = abs(v)
        if a > big:
            big = a
        elif a != a:
            nan = True
    if big == math.inf:
        return math.inf
    if nan:
        return math.nan
    if big == 0.0:
        return 0.0
    s = 0.0
    for v in x:
        r = v / big
        s += r * r
    return big * math.sqrt(s)


def det(M: Matrix) -> float:
    """Determinant of a square matrix."""
    k = len(M)
    if k == 1:
        return M[0][0]
    if k == 2:
        return M[0][0] * M[1][1] - M[0][1] * M[1][0]
    if k == 3:
        (a, b, c), (d, e, f), (g, h, i) = M
        return a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    return float(np.linalg.det(np.array(M)))


def adjugate(M: Matrix) -> Matrix:
    """Adjugate (transposed cofactor matrix) of a 1 x 1, 2 x 2 or 3 x 3 matrix: adj(M) M = det(M) I."""
    k = len(M)
    if k == 1:
        return [[1.0]]
    if k == 2:
        (a, b), (c, d) = M
        return [[d, -b], [-c, a]]
    (a, b, c), (d, e, f), (g, h, i) = M
    return [[e * i - f * h, c * h - b * i, b * f - c * e],
            [f * g - d * i, a * i - c * g, c * d - a * f],
            [d * h - e * g, b * g - a * h, a * e - b * d]]


def solve(M: Matrix, b: Vector) -> Vector:
    """x with M x = b; LinAlgError if M is exactly singular."""
    if len(M) > 3:
        return np.linalg.solve(np.array(M), np.array(b)).tolist()
    d = det(M)
    if d == 0.0 or not math.isfinite(d):
        raise np.linalg.LinAlgError("Singular matrix")
    return [sum(map(mul, row, b)) / d for row in adjugate(M)]


def null_vector(J: Matrix) -> Vector:
    """Generalized cross product of an m x (m + 1) matrix: N_i = (-1)^(i+1) det(J without column i).

    The same vector as :func:`cmgphysics.measures.null_vector` (J N = 0, |N| = m).
    """
    n = len(J[0])
    if n != len(J) + 1:
        raise ValueError(f"the generalized cross product needs n = m + 1 columns (one degree of redundancy); "
                         f"got a {len(J)}x{n} Jacobian")
    if n == 4:      # 3 x 4: the 2 x 2 minors of rows 2 and 3, then expansion along row 1
        (a0, a1, a2, a3), (b0, b1, b2, b3), (c0, c1, c2, c3) = J
        m01, m02, m03 = b0 * c1 - b1 * c0, b0 * c2 - b2 * c0, b0 * c3 - b3 * c0
        m12, m13, m23 = b1 * c2 - b2 * c1, b1 * c3 - b3 * c1, b2 * c3 - b3 * c2
        return [a1 * m23 - a2 * m13 + a3 * m12, -(a0 * m23 - a2 * m03 + a3 * m02),
                a0 * m13 - a1 * m03 + a3 * m01, -(a0 * m12 - a1 * m02 + a2 * m01)]
    out = []
    for i in range(n):
        minor = [row[:i] + row[i + 1:] for row in J]
        out.append(det(minor) if i % 2 == 0 else -det(minor))
    return out


def solve_det(A: Matrix, b: Vector) -> tuple[float, Vector | None]:
    """(det(A), x with A x = b) by Gaussian elimination with partial pivoting (the first row of largest
    |pivot|, as LAPACK's getrf chooses); x is None where a pivot is exactly zero (det(A) then 0.0)."""
    n = len(A)
    U = [list(row) for row in A]
    y = list(b)
    det = 1.0
    for k in range(n):
        p, big = k, abs(U[k][k])
        for i in range(k + 1, n):
            if abs(U[i][k]) > big:
                p, big = i, abs(U[i][k])
        if big == 0.0:
            return 0.0, None
        if p != k:
            U[k], U[p] = U[p], U[k]
            y[k], y[p] = y[p], y[k]
            det = -det
        pivot = U[k][k]
        det = det * pivot
        for i in range(k + 1, n):
            f = U[i][k] / pivot
            row, top = U[i], U[k]
            for j in range(k + 1, n):
                row[j] = row[j] - f * top[j]
            y[i] = y[i] - f * y[k]
    x = [0.0] * n
    for i in range(n - 1, -1, -1):
        s = y[i]
        for j in range(i + 1, n):
            s = s - U[i][j] * x[j]
        x[i] = s / U[i][i]
    return det, x


#: one-sided Jacobi: columns i, j count as orthogonal once |c_i . c_j| <= JACOBI_TOL |c_i| |c_j|
JACOBI_TOL = 1e-15
#: and it stops after this many sweeps over the pairs whatever is left (a 4 x 4 takes 4 to 6)
JACOBI_SWEEPS = 30


def jacobi_rotation(alpha: float, beta: float, gamma: float) -> tuple[float, float, float]:
    """(t, c, s): the plane rotation [[c, s], [-s, c]] that makes [[alpha, gamma], [gamma, beta]] diagonal
    (gamma != 0), t = s / c the smaller root of t^2 + 2 zeta t - 1 = 0, zeta = (beta - alpha) / (2 gamma)
    (Golub and Van Loan, sym.schur2); the step of both Jacobi methods below."""
    zeta = (beta - alpha) / (2.0 * gamma)
    if abs(zeta) > 1e150:       # zeta^2 would overflow: t = 1 / (2 zeta) to first order
        t = 0.5 / zeta
    else:
        t = math.copysign(1.0, zeta) / (abs(zeta) + math.sqrt(1.0 + zeta * zeta))
    c = 1.0 / math.sqrt(1.0 + t * t)
    return t, c, c * t


def singular_values(A: Matrix) -> Vector:
    """The singular values of a small matrix, largest first: one-sided Jacobi (Hestenes 1958) on the
    columns, which, unlike the eigenvalues of A^T A, keeps the small ones accurate relative to the largest
    (a condition number up to about 1e15 is resolved)."""
    m = len(A)
    cols = [list(c) for c in zip(*A)]
    n = len(cols)
    for _ in range(JACOBI_SWEEPS):
        rotated = False
        for i in range(n - 1):
            for j in range(i + 1, n):
                u, v = cols[i], cols[j]
                alpha = beta = gamma = 0.0
                for k in range(m):
                    alpha = alpha + u[k] * u[k]
                    beta = beta + v[k] * v[k]
                    gamma = gamma + u[k] * v[k]
                if abs(gamma) <= JACOBI_TOL * math.sqrt(alpha * beta):
                    continue
                rotated = True
                c, s = jacobi_rotation(alpha, beta, gamma)[1:]
                for k in range(m):
                    x, y = u[k], v[k]
                    u[k] = c * x - s * y
                    v[k] = s * x + c * y
        if not rotated:
            break
    out = []
    for c in cols:
        acc = 0.0
        for x in c:
            acc = acc + x * x
        out.append(math.sqrt(acc))
    return sorted(out, reverse=True)


def symmetric_eigen(A: Matrix) -> tuple[Vector, Matrix]:
    """(d, V): the eigenvalues of a small symmetric matrix, largest first, and their unit eigenvectors,
    V[j] the vector of d[j] (A V[j] = d[j] V[j]); by cyclic Jacobi rotations (two-sided, Golub and Van Loan,
    Matrix Computations, 4th ed., section 8.5.3), which kernels.c repeats operation for operation.

    Each sweep visits the pairs (p, q) in the order (0, 1), (0, 2), ..., (1, 2), ...; a pair counts as
    diagonal once |a_pq| <= JACOBI_TOL sqrt(|a_pp a_qq|) (for a Gram matrix J J^T that is the rule of
    :func:`singular_values` on the rows of J: a_pq = r_p . r_q), and is otherwise rotated so that a_pq = 0.
    The sweeps stop at the first that rotates nothing, or after JACOBI_SWEEPS (a 3 x 3 takes 3 to 5).
    Equal eigenvalues keep the order of the diagonal they end on (a stable sort), and the sign of each
    vector is the one the rotations leave (nothing downstream depends on it: SDA and DSEA use u_j u_j^T
    and (u_j . tau)^2).  Only the upper triangle of A is read.  The accuracy is LAPACK's (an eigenvalue
    within a few eps |A| of the exact one, tests/physics/test_linalg.py), but the last bits are these
    operations', the same on every machine."""
    m = len(A)
    a = [[float(A[min(i, j)][max(i, j)]) for j in range(m)] for i in range(m)]
    V = [[float(i == j) for j in range(m)] for i in range(m)]       # V[k][j]: component k of vector j
    for _ in range(JACOBI_SWEEPS):
        rotated = False
        for p in range(m - 1):
            for q in range(p + 1, m):
                apq = a[p][q]
                if abs(apq) <= JACOBI_TOL * math.sqrt(abs(a[p][p] * a[q][q])):
                    continue
                rotated = True
                t, c, s = jacobi_rotation(a[p][p], a[q][q], apq)
                a[p][p] = a[p][p] - t * apq
                a[q][q] = a[q][q] + t * apq
                a[p][q] = a[q][p] = 0.0
                for r in range(m):
                    if r != p and r != q:
                        x, y = a[r][p], a[r][q]
                        a[r][p] = a[p][r] = c * x - s * y
                        a[r][q] = a[q][r] = s * x + c * y
                for row in V:
                    x, y = row[p], row[q]
                    row[p] = c * x - s * y
                    row[q] = s * x + c * y
        if not rotated:
            break
    order = sorted(range(m), key=lambda j: -a[j][j])
    return [a[j][j] for j in order], [[V[k][j] for k in range(m)] for j in order]
