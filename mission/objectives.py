"""Informative objectives: the expected value of measurements predicted by maximum likelihood.

While planning, a measurement from a pose is predicted by maximum likelihood: every observed
cell with ``p > 0.5`` is seen as weed, every other cell as non-weed (the authors' code), and the
map is updated by Eq. 2 as if that had been observed. Two gains compare the map before and after:

- information (Eq. 3): the reduction of map entropy, ``H(M_t) - H(M_t+1)``;
- classification (Eq. 4): the reduction of the unclassified set, ``|U_t| - |U_t+1|``.

The time-varying objective of Alg. 1 chooses between them per viewpoint (``choose_objective``).
"""

from __future__ import annotations

from enum import StrEnum
from typing import TYPE_CHECKING

import numpy as np

from mission.map import WeedMap, cell_entropy

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from mission.sensor import SensorModel

__all__ = ["Gain", "Objective", "Prediction", "choose_objective", "predicted_path_gain"]


class Objective(StrEnum):
    """Global viewpoint objectives of paper Section VI-B."""

    INFORMATION = "information"
    CLASSIFICATION = "classification"
    TIME_VARYING = "time-varying"


class Gain(StrEnum):
    """The gain a single measurement is scored by (the time-varying objective picks one)."""

    INFORMATION = "information"
    CLASSIFICATION = "classification"


def choose_objective(
    objective: Objective, elapsed_s: float, budget_s: float, rng: np.random.Generator
) -> Gain:
    """Alg. 1, line 3: with the time-varying objective, information if ``t / B < rand``."""
    if objective is Objective.INFORMATION:
        return Gain.INFORMATION
    if objective is Objective.CLASSIFICATION:
        return Gain.CLASSIFICATION
    return Gain.INFORMATION if elapsed_s / budget_s < rng.random() else Gain.CLASSIFICATION


class Prediction:
    """A working copy of the map on which ML-predicted measurements are applied in order.

    It keeps each cell's entropy beside its log-odds, so that a measurement's information gain
    costs one entropy evaluation of the footprint (the "after") rather than two.
    """

    __slots__ = ("entropy", "log_odds", "sensor", "wmap")

    def __init__(
        self,
        wmap: WeedMap,
        sensor: SensorModel,
        log_odds: NDArray[np.float64] | None = None,
        entropy: NDArray[np.float64] | None = None,
    ) -> None:
        self.wmap = wmap
        self.sensor = sensor
        self.log_odds = (wmap.log_odds if log_odds is None else log_odds).copy()
        self.entropy = cell_entropy(self.log_odds) if entropy is None else entropy.copy()

    def copy(self) -> Prediction:
        return Prediction(self.wmap, self.sensor, self.log_odds, self.entropy)

    def measure(self, position: NDArray[np.float64], gain: Gain, apply: bool = True) -> float:
        """The gain of the ML-predicted measurement from ``position``; applied unless
        ``apply`` is False. Only the footprint's cells are read and written."""
        altitude = float(position[2])
        sensor = self.sensor
        if not sensor.informative(altitude):
            return 0.0
        fp = sensor.footprint(altitude)
        window = self.wmap.field.window(
            float(position[0]), float(position[1]), fp.half_x_m, fp.half_y_m
        )
        if window.empty:
            return 0.0
        inc_w, inc_nw = sensor.log_odds_increments(altitude)
        sl = window.slices()
        before = self.log_odds[sl]
        after = before + np.where(before > 0.0, inc_w, inc_nw)
        if gain is Gain.INFORMATION:
            h_after = cell_entropy(after)
            value = float(self.entropy[sl].sum() - h_after.sum())
            if apply:
                self.entropy[sl] = h_after
        else:
            lo, hi = self.wmap.nonweed_log_odds, self.wmap.weed_log_odds
            n_before = np.count_nonzero((before > lo) & (before < hi))
            n_after = np.count_nonzero((after > lo) & (after < hi))
            value = float(n_before - n_after)
            if apply:
                self.entropy[sl] = cell_entropy(after)
        if apply:
            self.log_odds[sl] = after
        return value

    def measure_all(self, positions: NDArray[np.float64], gain: Gain) -> float:
        """Total gain of measurements at ``positions`` (``(k, 3)``), applied in order."""
        return sum(self.measure(p, gain) for p in positions)


def predicted_path_gain(
    wmap: WeedMap, sensor: SensorModel, positions: NDArray[np.float64], gain: Gain
) -> float:
    """Total gain of ML measurements taken in order at ``positions`` (``(k, 3)``), on a copy."""
    return Prediction(wmap, sensor).measure_all(positions, gain)
