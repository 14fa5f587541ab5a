"""Polynomial segments in normalised time: basis, derivative factors, cost and mapping matrices.

Every segment of a trajectory is a polynomial of ``N`` coefficients (degree ``N - 1``) in the
*normalised* time ``τ = (t - t_i) / T_i ∈ [0, 1]``, coefficients stored by increasing power:
``p(τ) = c_0 + c_1 τ + … + c_{N-1} τ^{N-1}``. A derivative in physical time is the derivative in
``τ`` divided by ``T^order``. Working in ``τ`` makes the matrices of Richter, Bry & Roy 2013
("Polynomial trajectory planning for aggressive quadrotor flight in dense indoor environments",
ISRR 2013, Sec. 3) constant for a given ``(N, r)``: they are computed once, exactly in rational
arithmetic, and cached; a segment of duration ``T`` only rescales them by powers of ``T``:

- Richter's cost matrix ``Q`` of ``∫ (d^r p / dt^r)^2 dt`` becomes ``T^(1 - 2r) Q₀`` on the
  normalised coefficients;
- Richter's mapping ``A p = d`` from coefficients to end-point derivatives becomes ``A₀``
  followed by ``diag(T^-k)`` on the derivatives of order ``k``.
"""

from __future__ import annotations

from fractions import Fraction
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from numpy.typing import NDArray

__all__ = [
    "basis",
    "cost_matrix",
    "derivative_factors",
    "evaluate",
    "inverse_mapping_exact",
    "inverse_mapping_matrix",
    "invert_exact",
    "mapping_matrix",
    "segment_cost_exact",
    "segment_cost_matrix",
]


def _falling(k: int, order: int) -> int:
    """``k (k - 1) … (k - order + 1)``, the factor in ``d^order t^k / dt^order``."""
    out = 1
    for j in range(order):
        out *= k - j
    return out


def _frozen(a: NDArray[np.float64]) -> NDArray[np.float64]:
    a.flags.writeable = False
    return a


@lru_cache(maxsize=64)
def derivative_factors(n_coefficients: int, order: int) -> NDArray[np.float64]:
    """Factors ``k! / (k - order)!`` (0 for ``k < order``) of the ``order``-th derivative, ``(N,)``.

    The same factors fill the rows of the mapping matrix ``A`` and the cost matrix ``Q``.
    """
    return _frozen(
        np.array([float(_falling(k, order)) for k in range(n_coefficients)], dtype=np.float64)
    )


def basis(tau: NDArray[np.float64], n_coefficients: int, order: int = 0) -> NDArray[np.float64]:
    """Vandermonde rows ``(n, N)`` of the ``order``-th ``τ``-derivative at ``tau`` ``(n,)``.

    ``basis(tau, N, q) @ c`` is ``d^q p / dτ^q`` at ``tau``; divide by ``T^q`` for physical time.
    """
    tau = np.asarray(tau, dtype=np.float64)
    powers = np.arange(n_coefficients, dtype=np.float64) - order
    factors = derivative_factors(n_coefficients, order)
    rows = np.power(tau[:, None], np.maximum(powers, 0.0)[None, :])
    out: NDArray[np.float64] = rows * factors[None, :]
    return out


@lru_cache(maxsize=64)
def _cost_matrix_exact(n_coefficients: int, derivative: int) -> tuple[tuple[Fraction, ...], ...]:
    rows = []
    for i in range(n_coefficients):
        row = []
        for j in range(n_coefficients):
            if i < derivative or j < derivative:
                row.append(Fraction(0))
            else:
                row.append(
                    Fraction(
                        _falling(i, derivative) * _falling(j, derivative),
                        i + j - 2 * derivative + 1,
                    )
                )
        rows.append(tuple(row))
    return tuple(rows)


@lru_cache(maxsize=64)
def cost_matrix(n_coefficients: int, derivative: int) -> NDArray[np.float64]:
    """``Q₀``: ``∫₀¹ (d^r p / dτ^r)^2 dτ = cᵀ Q₀ c`` (Richter's ``Q`` with ``T = 1``), ``(N, N)``.

    ``Q₀[i, j] = i!/(i-r)! · j!/(j-r)! / (i + j - 2r + 1)`` for ``i, j ≥ r``, else 0.
    """
    exact = _cost_matrix_exact(n_coefficients, derivative)
    return _frozen(np.array([[float(x) for x in row] for row in exact], dtype=np.float64))


def _mapping_exact(n_coefficients: int) -> list[list[Fraction]]:
    half = n_coefficients // 2
    return [
        [
            Fraction(_falling(k, order)) if k >= order and (end == 1 or k == order) else Fraction(0)
            for k in range(n_coefficients)
        ]
        for end in (0, 1)
        for order in range(half)
    ]


def invert_exact(m: list[list[Fraction]]) -> list[list[Fraction]]:
    """Gauss-Jordan elimination in rational arithmetic (the matrices are small and fixed)."""
    n = len(m)
    aug = [[*row, *(Fraction(int(i == j)) for j in range(n))] for i, row in enumerate(m)]
    for col in range(n):
        pivot = next(r for r in range(col, n) if aug[r][col] != 0)
        aug[col], aug[pivot] = aug[pivot], aug[col]
        p = aug[col][col]
        aug[col] = [x / p for x in aug[col]]
        for r in range(n):
            if r != col and aug[r][col] != 0:
                f = aug[r][col]
                aug[r] = [x - f * y for x, y in zip(aug[r], aug[col], strict=True)]
    return [row[n:] for row in aug]


@lru_cache(maxsize=64)
def mapping_matrix(n_coefficients: int) -> NDArray[np.float64]:
    """``A₀``: end-point ``τ``-derivatives ``[d_k(0)…, d_k(1)…] = A₀ c``, ``k = 0 … N/2 - 1``.

    Richter's mapping ``A p = d`` for one segment with ``T = 1``; ``(N, N)``.
    """
    exact = _mapping_exact(n_coefficients)
    return _frozen(np.array([[float(x) for x in row] for row in exact], dtype=np.float64))


@lru_cache(maxsize=64)
def inverse_mapping_exact(n_coefficients: int) -> tuple[tuple[Fraction, ...], ...]:
    """``A₀⁻¹`` in rational arithmetic."""
    return tuple(tuple(row) for row in invert_exact(_mapping_exact(n_coefficients)))


@lru_cache(maxsize=64)
def inverse_mapping_matrix(n_coefficients: int) -> NDArray[np.float64]:
    """``A₀⁻¹``, computed exactly: normalised coefficients from normalised end-point derivatives."""
    inv = inverse_mapping_exact(n_coefficients)
    return _frozen(np.array([[float(x) for x in row] for row in inv], dtype=np.float64))


@lru_cache(maxsize=64)
def segment_cost_exact(n_coefficients: int, derivative: int) -> tuple[tuple[Fraction, ...], ...]:
    """``H₀`` (see :func:`segment_cost_matrix`) in rational arithmetic."""
    inv = inverse_mapping_exact(n_coefficients)
    q = _cost_matrix_exact(n_coefficients, derivative)
    n = n_coefficients
    qa = [[sum((q[i][k] * inv[k][j] for k in range(n)), Fraction(0)) for j in range(n)]
          for i in range(n)]
    return tuple(
        tuple(sum((inv[k][i] * qa[k][j] for k in range(n)), Fraction(0)) for j in range(n))
        for i in range(n)
    )


@lru_cache(maxsize=64)
def segment_cost_matrix(n_coefficients: int, derivative: int) -> NDArray[np.float64]:
    """``H₀ = A₀⁻ᵀ Q₀ A₀⁻¹``: the cost of one unit-time segment as a quadratic form in its end-point
    derivatives (one segment's block of Richter's ``R = C A⁻ᵀ Q A⁻¹ Cᵀ``), exact.

    For a segment of duration ``T`` and physical end-point derivatives ``d`` (order ``k_a`` at row
    ``a``) the cost is ``Σ_ab H₀[a, b] T^(1 - 2r + k_a + k_b) d_a d_b``.
    """
    h = segment_cost_exact(n_coefficients, derivative)
    return _frozen(np.array([[float(x) for x in row] for row in h], dtype=np.float64))


def evaluate(
    coefficients: NDArray[np.float64],
    segment: NDArray[np.intp],
    tau: NDArray[np.float64],
    inv_duration: NDArray[np.float64],
    order: int = 0,
) -> NDArray[np.float64]:
    """The ``order``-th physical-time derivative of segments ``segment`` at normalised ``tau``.

    ``coefficients`` is ``(m, N, d)`` (normalised), ``segment``, ``tau`` and ``inv_duration``
    (``1 / T`` of each sample's segment) are ``(n,)``; returns ``(n, d)``. One batched product, no
    loop over samples.
    """
    n_coefficients = coefficients.shape[1]
    if order >= n_coefficients:
        return np.zeros((tau.shape[0], coefficients.shape[2]), dtype=np.float64)
    rows = basis(tau, n_coefficients, order)
    values: NDArray[np.float64] = np.einsum("nk,nkd->nd", rows, coefficients[segment])
    if order:
        values *= (inv_duration**order)[:, None]
    return values
