"""Dense linear algebra for matrices of a few rows (3–7), compiled.

numba maps ``@`` and ``np.linalg`` to BLAS/LAPACK through SciPy; for 3×3 to 7×7 matrices plain
loops are faster than a library call and need no SciPy. ``tests/test_kernels.py`` checks each
against numpy.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def matmul(A, B):
    """A (m, k) · B (k, n)."""
    m, k = A.shape
    n = B.shape[1]
    C = np.zeros((m, n))
    for i in range(m):
        for l in range(k):
            a = A[i, l]
            if a != 0.0:
                for j in range(n):
                    C[i, j] += a * B[l, j]
    return C


@njit(cache=True)
def matmul_t(A, B):
    """A (m, k) · B (n, k)ᵀ."""
    m, k = A.shape
    n = B.shape[0]
    C = np.empty((m, n))
    for i in range(m):
        for j in range(n):
            s = 0.0
            for l in range(k):
                s += A[i, l] * B[j, l]
            C[i, j] = s
    return C


@njit(cache=True)
def t_matmul(A, B):
    """A (k, m)ᵀ · B (k, n)."""
    k, m = A.shape
    n = B.shape[1]
    C = np.zeros((m, n))
    for l in range(k):
        for i in range(m):
            a = A[l, i]
            if a != 0.0:
                for j in range(n):
                    C[i, j] += a * B[l, j]
    return C


@njit(cache=True)
def dot(a, b):
    """a · b for vectors."""
    s = 0.0
    for i in range(a.shape[0]):
        s += a[i] * b[i]
    return s


@njit(cache=True)
def matvec(A, x):
    """A (m, n) · x (n,)."""
    m, n = A.shape
    y = np.zeros(m)
    for i in range(m):
        s = 0.0
        for j in range(n):
            s += A[i, j] * x[j]
        y[i] = s
    return y


@njit(cache=True)
def matvec_t(A, x):
    """A (m, n)ᵀ · x (m,)."""
    m, n = A.shape
    y = np.zeros(n)
    for i in range(m):
        xi = x[i]
        for j in range(n):
            y[j] += A[i, j] * xi
    return y


@njit(cache=True)
def cholesky(A):
    """(L, ok): the lower-triangular L with L Lᵀ = A for a symmetric positive definite A;
    ok False (and L meaningless) if A is not."""
    n = A.shape[0]
    L = np.zeros((n, n))
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            return L, False
        L[j, j] = math.sqrt(s)
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / L[j, j]
    return L, True


@njit(cache=True)
def spd_inverse(A):
    """(A⁻¹, ok) of a symmetric positive definite A, by Cholesky (ok False if A is not SPD)."""
    n = A.shape[0]
    L, ok = cholesky(A)
    inv = np.zeros((n, n))
    if not ok:
        return inv, False
    Linv = np.zeros((n, n))  # L⁻¹ by forward substitution, column by column
    for j in range(n):
        Linv[j, j] = 1.0 / L[j, j]
        for i in range(j + 1, n):
            s = 0.0
            for k in range(j, i):
                s -= L[i, k] * Linv[k, j]
            Linv[i, j] = s / L[i, i]
    for i in range(n):  # A⁻¹ = L⁻ᵀ L⁻¹
        for j in range(i + 1):
            s = 0.0
            for k in range(i, n):
                s += Linv[k, i] * Linv[k, j]
            inv[i, j] = s
            inv[j, i] = s
    return inv, True


@njit(cache=True)
def symmetric_eigen(A, tolerance=1e-15, max_sweeps=50):
    """(w (n,), V (n, n)) with A = V diag(w) Vᵀ for a symmetric A, by cyclic Jacobi rotations
    (Golub & Van Loan, Alg. 8.4.3) until the off-diagonal part is below `tolerance` × ‖A‖_F."""
    n = A.shape[0]
    a = A.copy()
    V = np.eye(n)
    norm = 0.0
    for i in range(n):
        for j in range(n):
            norm += a[i, j] * a[i, j]
    threshold = tolerance * math.sqrt(norm)
    for _ in range(max_sweeps):
        off = 0.0
        for i in range(n):
            for j in range(i + 1, n):
                off += a[i, j] * a[i, j]
        if math.sqrt(2.0 * off) <= threshold:
            break
        for p in range(n - 1):
            for q in range(p + 1, n):
                apq = a[p, q]
                if apq == 0.0:
                    continue
                theta = (a[q, q] - a[p, p]) / (2.0 * apq)
                t = (1.0 if theta >= 0.0 else -1.0) / (abs(theta) + math.sqrt(theta * theta + 1.0))
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                for k in range(n):  # a ← a J (columns p, q)
                    akp, akq = a[k, p], a[k, q]
                    a[k, p], a[k, q] = c * akp - s * akq, s * akp + c * akq
                for k in range(n):  # a ← Jᵀ a (rows p, q)
                    apk, aqk = a[p, k], a[q, k]
                    a[p, k], a[q, k] = c * apk - s * aqk, s * apk + c * aqk
                for k in range(n):
                    vkp, vkq = V[k, p], V[k, q]
                    V[k, p], V[k, q] = c * vkp - s * vkq, s * vkp + c * vkq
    w = np.empty(n)
    for i in range(n):
        w[i] = a[i, i]
    return w, V
