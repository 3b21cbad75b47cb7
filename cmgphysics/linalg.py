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
matrix, as ``numpy.linalg.solve`` does.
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
