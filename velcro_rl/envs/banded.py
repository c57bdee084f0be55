"""Symmetric banded linear algebra for the strip integrator, compiled by numba.

A symmetric banded matrix of half bandwidth ``kd`` is stored by rows of its lower triangle:
``band[i, m] = A[i, i - kd + m]`` (``m = kd`` is the diagonal). Its Cholesky factor ``L`` overwrites it
in the same layout. The strip's step matrix has ``kd = 3 * rows + 2`` (nodes ordered column by column,
3 dofs each; :mod:`velcro_rl.envs.strip_kernels`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

JIT = dict(cache=True, nogil=True, error_model="numpy")
"""numba options of every strip kernel."""
# The banded algebra may reorder its sums (so they vectorise); no other fast-math licence, so NaN
# still fails the positive-definiteness check.
_ALGEBRA = dict(JIT, fastmath={"reassoc", "contract"})


@njit(**_ALGEBRA)
def banded_cholesky(band: np.ndarray, n: int) -> bool:
    """Factors the leading ``n`` x ``n`` block in place (``A = L L^T``); False if not positive definite.

    Right-looking: column ``k`` of ``L`` updates the rows below it. Each row update runs over the
    whole band (``kd + 1`` entries) against a zero-padded copy of the column, so every inner loop
    has the same length; the extra terms are exact zeros. Measured here: 1.4x faster than the
    same update over just the trailing triangle, 2x faster than dot products along rows.
    """
    kd = band.shape[1] - 1
    column = np.zeros(2 * kd + 1)  # column[kd + m] = L[k + m, k] for m = 1..kd; zero elsewhere
    for k in range(n):
        pivot = band[k, kd]
        if not pivot > 0.0:  # also catches NaN
            return False
        pivot = math.sqrt(pivot)
        band[k, kd] = pivot
        last = min(kd, n - 1 - k)
        for m in range(1, last + 1):
            band[k + m, kd - m] /= pivot
            column[kd + m] = band[k + m, kd - m]
        for m in range(last + 1, kd + 1):
            column[kd + m] = 0.0
        for m in range(1, last + 1):
            # Row k + m, band entry b is column k + m - kd + b: A[k + m, k + j] -= L[k + m, k] L[k + j, k].
            f = column[kd + m]
            row = band[k + m]
            for b in range(kd + 1):
                row[b] -= f * column[b + m]
    return True


@njit(**_ALGEBRA)
def banded_solve(factor: np.ndarray, rhs: np.ndarray, n: int) -> None:
    """Solves ``L L^T x = rhs`` in place for the leading ``n`` entries of the vector ``rhs``."""
    kd = factor.shape[1] - 1
    for i in range(n):  # L y = rhs
        s = rhs[i]  # a local accumulator: rhs[i] and rhs[k] may alias for the compiler
        for k in range(max(0, i - kd), i):
            s -= factor[i, k - i + kd] * rhs[k]
        rhs[i] = s / factor[i, kd]
    for i in range(n - 1, -1, -1):  # L^T x = y
        s = rhs[i]
        for k in range(i + 1, min(n, i + kd + 1)):
            s -= factor[k, i - k + kd] * rhs[k]
        rhs[i] = s / factor[i, kd]


@njit(**_ALGEBRA)
def banded_solve6(factor: np.ndarray, rhs: np.ndarray, n: int) -> None:
    """:func:`banded_solve` for six right-hand sides at once (``rhs`` [rows, 6], C order): six
    independent accumulators per row keep the CPU's pipelines full, so this costs about one solve."""
    kd = factor.shape[1] - 1
    for i in range(n):
        s0, s1, s2, s3, s4, s5 = rhs[i, 0], rhs[i, 1], rhs[i, 2], rhs[i, 3], rhs[i, 4], rhs[i, 5]
        for k in range(max(0, i - kd), i):
            f = factor[i, k - i + kd]
            s0 -= f * rhs[k, 0]
            s1 -= f * rhs[k, 1]
            s2 -= f * rhs[k, 2]
            s3 -= f * rhs[k, 3]
            s4 -= f * rhs[k, 4]
            s5 -= f * rhs[k, 5]
        inv = 1.0 / factor[i, kd]
        rhs[i, 0], rhs[i, 1], rhs[i, 2] = s0 * inv, s1 * inv, s2 * inv
        rhs[i, 3], rhs[i, 4], rhs[i, 5] = s3 * inv, s4 * inv, s5 * inv
    for i in range(n - 1, -1, -1):
        s0, s1, s2, s3, s4, s5 = rhs[i, 0], rhs[i, 1], rhs[i, 2], rhs[i, 3], rhs[i, 4], rhs[i, 5]
        for k in range(i + 1, min(n, i + kd + 1)):
            f = factor[k, i - k + kd]
            s0 -= f * rhs[k, 0]
            s1 -= f * rhs[k, 1]
            s2 -= f * rhs[k, 2]
            s3 -= f * rhs[k, 3]
            s4 -= f * rhs[k, 4]
            s5 -= f * rhs[k, 5]
        inv = 1.0 / factor[i, kd]
        rhs[i, 0], rhs[i, 1], rhs[i, 2] = s0 * inv, s1 * inv, s2 * inv
        rhs[i, 3], rhs[i, 4], rhs[i, 5] = s3 * inv, s4 * inv, s5 * inv
