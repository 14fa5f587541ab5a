"""The informative path planner: paper Alg. 1, ``replan_path``.

Each replan has two stages:

1. Global viewpoint selection (Alg. 1, lines 2-10): starting from the current pose, greedily add
   the lattice point with the best rate ``gain / max(travel time, 1 / f)`` (the problem's objective,
   Eq. 1, applied one viewpoint at a time) until the horizon holds H viewpoints, the current pose
   counting as the first. After each choice the ML-predicted measurement there is applied to a copy
   of the map, so the next choice sees what the previous one will have learnt. Intermediate points
   are interpolated between consecutive viewpoints (line 10).
2. Optimisation (line 11): CMA-ES refines the polynomial trajectory through these points, maximising
   the predicted gain of the measurements taken every 1 / f s along it per unit of flight time
   (Eq. 1). "Global" moves every point but the current pose; "local" only the intermediate ones;
   "none" keeps the greedy points. The best candidate is returned only if it beats the greedy start.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import TYPE_CHECKING

import numpy as np

from mission.errors import ConfigError
from mission.lattice import LatticeConfig, build_lattice
from mission.objectives import Gain, Objective, Prediction, choose_objective
from mission.trajectory import DynamicLimits, State, Trajectory, TrajectoryConfig, plan_trajectory

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from mission.field import Field
    from mission.map import WeedMap
    from mission.sensor import SensorModel

__all__ = [
    "CmaConfig",
    "InformativePlanner",
    "Optimizer",
    "Plan",
    "PlanDiagnostics",
    "PlannerConfig",
    "measurement_times",
]

Clock = Callable[[], float]


class Optimizer(StrEnum):
    """CMA-ES variants of paper Section VI-B."""

    NONE = "none"
    LOCAL = "local"
    GLOBAL = "global"


@dataclass(frozen=True, slots=True)
class CmaConfig:
    """CMA-ES settings: the authors' by default (population 25, 45 iterations, sigma 3, 3, 4 m)."""

    population: int = 25
    max_iterations: int = 45
    sigma_m: tuple[float, float, float] = (3.0, 3.0, 4.0)
    tol_fun: float = 1e-9

    def __post_init__(self) -> None:
        if not (isinstance(self.population, int) and self.population >= 2):
            raise ConfigError(f"cma.population must be an integer >= 2, got {self.population!r}")
        if not (isinstance(self.max_iterations, int) and self.max_iterations >= 1):
            raise ConfigError(
                f"cma.max_iterations must be an integer >= 1, got {self.max_iterations!r}"
            )
        if len(self.sigma_m) != 3 or not all(s > 0 for s in self.sigma_m):
            raise ConfigError(f"cma.sigma_m must be three positive lengths, got {self.sigma_m}")
        if not self.tol_fun >= 0:
            raise ConfigError(f"cma.tol_fun must be >= 0, got {self.tol_fun}")


@dataclass(frozen=True, slots=True)
class PlannerConfig:
    """Horizon, objective and optimiser of the informative planner (paper's set-up by default).

    ``time_varying_fallback``: when the time-varying objective draws classification and nothing
    is left to classify, look for information instead (``True``); ``False`` ends the plan there,
    as a literal reading of Alg. 1 does (the mission then stops although entropy remains).
    """

    horizon: int = 5
    objective: Objective = Objective.TIME_VARYING
    optimizer: Optimizer = Optimizer.GLOBAL
    intermediate_points: int = 1
    cma: CmaConfig = field(default_factory=CmaConfig)
    time_varying_fallback: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.time_varying_fallback, bool):
            raise ConfigError(
                "planner.time_varying_fallback must be true or false, got "
                f"{self.time_varying_fallback!r}"
            )
        if not (isinstance(self.horizon, int) and self.horizon >= 2):
            raise ConfigError(f"planner.horizon must be an integer >= 2, got {self.horizon!r}")
        if not (isinstance(self.intermediate_points, int) and self.intermediate_points >= 0):
            raise ConfigError(
                "planner.intermediate_points must be an integer >= 0, got "
                f"{self.intermediate_points!r}"
            )
        try:
            object.__setattr__(self, "objective", Objective(self.objective))
        except ValueError:
            allowed = ", ".join(o.value for o in Objective)
            raise ConfigError(
                f"planner.objective must be one of {allowed}; got {self.objective!r}"
            ) from None
        try:
            object.__setattr__(self, "optimizer", Optimizer(self.optimizer))
        except ValueError:
            allowed = ", ".join(o.value for o in Optimizer)
            raise ConfigError(
                f"planner.optimizer must be one of {allowed}; got {self.optimizer!r}"
            ) from None


@dataclass(frozen=True, slots=True)
class PlanDiagnostics:
    """What a replan did: objective values are predicted gain per second of flight (Eq. 1)."""

    evaluations: int
    objective_before: float
    objective_after: float
    planning_time_s: float | None
    gain: Gain
    optimizer: str


@dataclass(frozen=True)
class Plan:
    """A trajectory to fly, when to measure along it (seconds from its start), and diagnostics."""

    trajectory: Trajectory
    measurement_times_s: NDArray[np.float64]
    viewpoints: NDArray[np.float64]
    diagnostics: PlanDiagnostics


def measurement_times(
    duration_s: float, period_s: float, first_s: float, until_s: float | None = None
) -> NDArray[np.float64]:
    """Times ``first_s, first_s + period_s, ...`` within ``[0, min(duration_s, until_s)]``."""
    end = duration_s if until_s is None else min(duration_s, until_s)
    first = max(first_s, 0.0)
    if end < first:
        return np.empty(0)
    n = math.floor((end - first) / period_s + 1e-9) + 1
    return first + period_s * np.arange(n, dtype=np.float64)


def rest_to_rest_time_s(distance_m: NDArray[np.float64], limits: DynamicLimits) -> (
    NDArray[np.float64]
):
    """Travel time of a straight rest-to-rest move under the speed and acceleration limits.

    The trapezoidal (or, for short moves, triangular) velocity profile: monotonic in distance.
    """
    v, a = limits.speed_m_s, limits.accel_m_s2
    d = np.asarray(distance_m, dtype=np.float64)
    short = d < v * v / a
    out: NDArray[np.float64] = np.where(short, 2.0 * np.sqrt(d / a), d / v + v / a)
    return out


class InformativePlanner:
    """Paper Alg. 1 over a fixed field, sensor and lattice."""

    def __init__(
        self,
        field: Field,
        sensor: SensorModel,
        lattice: LatticeConfig | None = None,
        config: PlannerConfig | None = None,
        limits: DynamicLimits | None = None,
        trajectory: TrajectoryConfig | None = None,
    ) -> None:
        self.field = field
        self.sensor = sensor
        self.lattice_config = lattice or LatticeConfig()
        self.config = config or PlannerConfig()
        self.limits = limits or DynamicLimits()
        self.trajectory_config = trajectory or TrajectoryConfig()
        self.lattice = build_lattice(field, sensor, self.lattice_config)
        self._lower = np.array([0.0, 0.0, self.lattice_config.min_altitude_m])
        self._upper = np.array([field.width_m, field.height_m, self.lattice_config.max_altitude_m])

    # --- Alg. 1 ------------------------------------------------------------------------------

    def plan(
        self,
        wmap: WeedMap,
        state: State,
        elapsed_s: float,
        budget_s: float,
        rng: np.random.Generator,
        first_measurement_s: float = 0.0,
        clock: Clock | None = None,
    ) -> Plan | None:
        """Replan from ``state`` at mission time ``elapsed_s``; ``None`` if nothing is left

        ``first_measurement_s`` is how long after the plan's start the camera may next measure.
        ``clock``, if given, times the replan (the core never reads a clock of its own).
        """
        started = clock() if clock is not None else None
        points, is_global, gains = self.select_viewpoints(wmap, state, elapsed_s, budget_s, rng)
        if points is None:
            return None
        gain = _vote(gains)
        remaining_s = budget_s - elapsed_s

        evaluations = 0
        base = Prediction(wmap, self.sensor)

        def fitness(vertices: NDArray[np.float64]) -> tuple[float, Trajectory]:
            nonlocal evaluations
            evaluations += 1
            return self._fitness(base, state, vertices, gain, first_measurement_s, remaining_s)

        before, best_traj = fitness(points)
        best_points, after = points, before
        movable = self._movable(is_global)
        if movable.any() and self.config.optimizer is not Optimizer.NONE:
            best_points, after, best_traj = self._cma(
                points, movable, fitness, before, best_traj, rng
            )
        period = self.sensor.period_s
        times = measurement_times(best_traj.duration_s, period, first_measurement_s, remaining_s)
        planning_time = None if started is None or clock is None else clock() - started
        return Plan(
            trajectory=best_traj,
            measurement_times_s=times,
            viewpoints=best_points,
            diagnostics=PlanDiagnostics(
                evaluations=evaluations,
                objective_before=-before,
                objective_after=-after,
                planning_time_s=planning_time,
                gain=gain,
                optimizer=self.config.optimizer.value,
            ),
        )

    def select_viewpoints(
        self,
        wmap: WeedMap,
        state: State,
        elapsed_s: float,
        budget_s: float,
        rng: np.random.Generator,
    ) -> tuple[NDArray[np.float64] | None, NDArray[np.bool_], list[Gain]]:
        """Alg. 1, lines 2-10: greedy global viewpoints with intermediate points between them.

        Returns the trajectory's vertices after the start (``(k, 3)``), which of them are global
        viewpoints, and the gain each global viewpoint was chosen by; ``None`` vertices when no
        lattice point would gain anything.
        """
        work = Prediction(wmap, self.sensor)
        current = np.asarray(state.position, dtype=np.float64)
        t = elapsed_s
        vertices: list[NDArray[np.float64]] = []
        is_global: list[bool] = []
        gains: list[Gain] = []
        min_time = self.sensor.period_s
        for _ in range(self.config.horizon - 1):
            gain = choose_objective(self.config.objective, t, budget_s, rng)
            distance = np.linalg.norm(self.lattice - current, axis=1)
            travel = rest_to_rest_time_s(distance, self.limits)
            score = self._scores(work, gain, travel, min_time)
            best = int(np.argmax(score))
            if not np.isfinite(score[best]) and self._falls_back(gain):
                # A classification draw with nothing left to classify: entropy may remain, so
                # the time-varying objective looks for information instead of ending the mission.
                gain = Gain.INFORMATION
                score = self._scores(work, gain, travel, min_time)
                best = int(np.argmax(score))
            if not np.isfinite(score[best]):
                break
            chosen = self.lattice[best]
            work.measure(chosen, gain)
            t += float(travel[best])
            for k in range(1, self.config.intermediate_points + 1):
                frac = k / (self.config.intermediate_points + 1)
                vertices.append(current + frac * (chosen - current))
                is_global.append(False)
            vertices.append(chosen.copy())
            is_global.append(True)
            gains.append(gain)
            current = chosen
        if not gains:
            return None, np.zeros(0, dtype=bool), []
        return np.array(vertices), np.array(is_global), gains

    def _scores(
        self, work: Prediction, gain: Gain, travel: NDArray[np.float64], min_time: float
    ) -> NDArray[np.float64]:
        """Each lattice point's predicted gain per second of travel (-inf where it gains nothing)."""
        values = np.array([work.measure(p, gain, apply=False) for p in self.lattice])
        score: NDArray[np.float64] = np.where(
            values > 0.0, values / np.maximum(travel, min_time), -np.inf
        )
        return score

    def _falls_back(self, gain: Gain) -> bool:
        return (
            gain is Gain.CLASSIFICATION
            and self.config.objective is Objective.TIME_VARYING
            and self.config.time_varying_fallback
        )

    # --- Alg. 1, line 11 ---------------------------------------------------------------------

    def _movable(self, is_global: NDArray[np.bool_]) -> NDArray[np.bool_]:
        if self.config.optimizer is Optimizer.GLOBAL:
            return np.ones_like(is_global)
        if self.config.optimizer is Optimizer.LOCAL:
            return ~is_global
        return np.zeros_like(is_global)

    def _fitness(
        self,
        base: Prediction,
        state: State,
        vertices: NDArray[np.float64],
        gain: Gain,
        first_measurement_s: float,
        remaining_s: float,
    ) -> tuple[float, Trajectory]:
        """Negative predicted gain per second of the trajectory through ``vertices`` (Eq. 1).

        Measurements are predicted every 1 / f s from ``first_measurement_s`` on, up to the end
        of the trajectory or of the budget, whichever comes first.
        """
        traj = plan_trajectory(state, vertices, self.limits, self.trajectory_config)
        times = measurement_times(
            traj.duration_s, self.sensor.period_s, first_measurement_s, remaining_s
        )
        total = base.copy().measure_all(traj.positions(times), gain)
        return -total / max(traj.duration_s, self.sensor.period_s), traj

    def _cma(
        self,
        points: NDArray[np.float64],
        movable: NDArray[np.bool_],
        fitness: Callable[[NDArray[np.float64]], tuple[float, Trajectory]],
        start_value: float,
        start_traj: Trajectory,
        rng: np.random.Generator,
    ) -> tuple[NDArray[np.float64], float, Trajectory]:
        """CMA-ES over the movable points' coordinates, bounded to the field and altitude range.

        Out-of-bounds candidates are repaired by pycma's boundary transformation. Randomness comes
        from ``rng`` alone, so a seeded run is reproducible.
        """
        import cma  # pycma costs seconds to import: only when the optimiser runs

        cfg = self.config.cma
        n_move = int(movable.sum())
        x0 = np.clip(points[movable], self._lower, self._upper).ravel()
        lower = np.tile(self._lower, n_move)
        upper = np.tile(self._upper, n_move)

        def randn(*shape: int) -> NDArray[np.float64]:
            return rng.standard_normal(shape)

        options = {
            "popsize": cfg.population,
            "maxiter": cfg.max_iterations,
            "tolfun": cfg.tol_fun,
            "bounds": [lower.tolist(), upper.tolist()],
            "CMA_stds": np.tile(cfg.sigma_m, n_move).tolist(),
            "seed": math.nan,
            "randn": randn,
            "verbose": -9,
            "verb_log": 0,
            "verb_disp": 0,
        }
        es = cma.CMAEvolutionStrategy(x0, 1.0, options)
        best_points, best_value, best_traj = points, start_value, start_traj
        candidate = points.copy()
        while not es.stop():
            xs = es.ask()
            values = []
            for x in xs:
                candidate[movable] = np.clip(np.reshape(x, (n_move, 3)), self._lower, self._upper)
                value, traj = fitness(candidate)
                values.append(value)
                if value < best_value:
                    best_points, best_value, best_traj = candidate.copy(), value, traj
            es.tell(xs, values)
        return best_points, best_value, best_traj


def _vote(gains: list[Gain]) -> Gain:
    """The global viewpoints vote on the optimisation objective (paper Section V-C); ties go to
    information."""
    n_info = sum(g is Gain.INFORMATION for g in gains)
    return Gain.INFORMATION if 2 * n_info >= len(gains) else Gain.CLASSIFICATION
