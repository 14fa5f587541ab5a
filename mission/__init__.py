"""The planning core: the weed map, the sensor model, the lattice, the objectives, polynomial
trajectories, the informative planner with CMA-ES (Popovic et al., ICRA 2017), lawnmower
coverage, the simulated mission, and the weed targets of a map. Pure and synchronous: time,
budget and randomness are passed in."""

from __future__ import annotations

import importlib
from typing import Any

# Exported names and the modules that define them; loaded on first use so that importing one
# piece of the core does not import all of it.
_EXPORTS = {
    "CmaConfig": "mission.planner",
    "ConfigError": "mission.errors",
    "DynamicLimits": "mission.trajectory",
    "Field": "mission.field",
    "Gain": "mission.objectives",
    "InformativePlanner": "mission.planner",
    "LatticeConfig": "mission.lattice",
    "LawnmowerConfig": "mission.lawnmower",
    "LawnmowerPlanner": "mission.lawnmower",
    "MapConfig": "mission.map",
    "MissionConfig": "mission.config",
    "MissionError": "mission.errors",
    "MissionResult": "mission.simulation",
    "Objective": "mission.objectives",
    "Optimizer": "mission.planner",
    "Plan": "mission.planner",
    "RigTreeConfig": "mission.rigtree",
    "RigTreePlanner": "mission.rigtree",
    "PlannerConfig": "mission.planner",
    "PlannerKind": "mission.experiment",
    "PlanningError": "mission.errors",
    "SensorModel": "mission.sensor",
    "SimulationConfig": "mission.simulation",
    "State": "mission.trajectory",
    "Trajectory": "mission.trajectory",
    "TrajectoryConfig": "mission.trajectory",
    "WeedField": "mission.groundtruth",
    "WeedMap": "mission.map",
    "WeedTarget": "mission.targets",
    "build_lattice": "mission.lattice",
    "clustered_weeds": "mission.groundtruth",
    "make_field": "mission.experiment",
    "make_planner": "mission.experiment",
    "mission_config_from_dict": "mission.config",
    "plan_trajectory": "mission.trajectory",
    "poisson_weeds": "mission.groundtruth",
    "run_mission": "mission.simulation",
    "run_trial": "mission.experiment",
    "targets_geojson": "mission.targets",
    "weed_targets": "mission.targets",
}

__all__ = list(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'mission' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)
