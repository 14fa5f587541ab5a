"""CMA-ES in a box: pycma's search with its boundary transformation applied to a whole population.

pycma handles box bounds (``bounds``, its default ``BoundTransform``) by searching an unbounded
genotype and mapping each candidate into the box with a periodic linear-quadratic transformation
(``cma.transformations.BoxConstraintsLinQuadTransformation``), one candidate at a time in
Python: about two thirds of its bookkeeping in the planner. :class:`BoxedCmaEs` runs pycma
without bounds on the same genotype (the mean starts at the transformation's inverse of ``x0``,
and the standard deviations are capped at a third of the box, as pycma does with bounds) and
maps the whole population at once with the same arithmetic, so the candidates are pycma's with
bounds bit for bit (a test compares the two).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from collections.abc import Callable

    from numpy.typing import NDArray

__all__ = ["MAXSTD_BOUNDRANGE", "BoxedCmaEs", "into_box"]

#: pycma's default ``maxstd_boundrange``: with bounds, no standard deviation exceeds this share of
#: the box's side.
MAXSTD_BOUNDRANGE = 1.0 / 3.0


def _margins(
    lower: NDArray[np.float64], upper: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The widths ``al``, ``au`` of the quadratic parts at the bounds, as pycma computes them."""
    from cma.transformations import linquad_margin_width

    pairs = list(zip(lower, upper, strict=True))
    al = np.array([min((u - lo) / 2, linquad_margin_width(lo)) for lo, u in pairs])
    au = np.array([min((u - lo) / 2, linquad_margin_width(u)) for lo, u in pairs])
    return al, au


def into_box(
    genotypes: NDArray[np.float64],
    lower: NDArray[np.float64],
    upper: NDArray[np.float64],
    al: NDArray[np.float64],
    au: NDArray[np.float64],
) -> NDArray[np.float64]:
    """pycma's ``BoxConstraintsLinQuadTransformation`` of each row of ``genotypes`` ``(P, n)``:
    the same elementwise steps (shift by the period, mirror, then the quadratic margins)."""
    y = np.array(genotypes, dtype=np.float64)
    shape = y.shape
    lb = np.broadcast_to(lower, shape)
    ub = np.broadcast_to(upper, shape)
    al_ = np.broadcast_to(al, shape)
    au_ = np.broadcast_to(au, shape)
    idx = (y < lb - 2 * al_ - (ub - lb) / 2.0) | (y > ub + 2 * au_ + (ub - lb) / 2.0)
    if idx.any():
        r = 2 * (ub[idx] - lb[idx] + al_[idx] + au_[idx])  # period
        s = lb[idx] - 2 * al_[idx] - (ub[idx] - lb[idx]) / 2.0  # start
        y[idx] -= r * ((y[idx] - s) // r)
    idx = y > ub + au_
    y[idx] -= 2 * (y[idx] - ub[idx] - au_[idx])
    idx = y < lb - al_
    y[idx] += 2 * (lb[idx] - al_[idx] - y[idx])
    idx = y < lb + al_
    y[idx] = lb[idx] + (y[idx] - (lb[idx] - al_[idx])) ** 2 / 4 / al_[idx]
    idx = y > ub - au_
    y[idx] = ub[idx] - (y[idx] - (ub[idx] + au_[idx])) ** 2 / 4 / au_[idx]
    return y


class BoxedCmaEs:
    """``cma.CMAEvolutionStrategy(x0, 1, {"bounds": [lower, upper], ...})``, faster.

    ``stds`` are the initial standard deviations per coordinate (``CMA_stds``); ``randn`` is
    pycma's source of normal samples. :meth:`ask` returns the population ``(P, n)`` inside the
    box, :meth:`tell` takes their values (lower is better).
    """

    def __init__(
        self,
        x0: NDArray[np.float64],
        lower: NDArray[np.float64],
        upper: NDArray[np.float64],
        stds: NDArray[np.float64],
        population: int,
        max_iterations: int,
        tol_fun: float,
        randn: Callable[..., NDArray[np.float64]],
    ) -> None:
        import cma
        from cma.transformations import BoxConstraintsLinQuadTransformation

        self._lower = np.asarray(lower, dtype=np.float64)
        self._upper = np.asarray(upper, dtype=np.float64)
        self._al, self._au = _margins(self._lower, self._upper)
        box = BoxConstraintsLinQuadTransformation(
            [[float(lo), float(u)] for lo, u in zip(self._lower, self._upper, strict=True)]
        )
        mean = box.inverse(np.asarray(x0, dtype=np.float64))
        options: dict[str, Any] = {
            "popsize": population,
            "maxiter": max_iterations,
            "tolfun": tol_fun,
            "CMA_stds": np.asarray(stds, dtype=np.float64).tolist(),
            "maxstd": ((self._upper - self._lower) * MAXSTD_BOUNDRANGE).tolist(),
            "seed": math.nan,
            "randn": randn,
            "verbose": -9,
            "verb_log": 0,
            "verb_disp": 0,
        }
        self._es = cma.CMAEvolutionStrategy(list(mean), 1.0, options)
        self._genotypes: list[NDArray[np.float64]] = []

    def stop(self) -> dict[str, Any]:
        """pycma's termination criteria met so far (empty: go on)."""
        result: dict[str, Any] = self._es.stop()
        return result

    def ask(self) -> NDArray[np.float64]:
        self._genotypes = self._es.ask()
        return into_box(np.asarray(self._genotypes), self._lower, self._upper, self._al, self._au)

    def tell(self, values: list[float]) -> None:
        self._es.tell(self._genotypes, values)
