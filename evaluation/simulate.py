"""One simulated mission over a seeded field: its JSON record and its summary table."""

from __future__ import annotations

import dataclasses
import json
import os
from typing import TYPE_CHECKING, Any

import numpy as np

from mission.config import MissionConfig, config_to_dict
from mission.experiment import PlannerKind, Trial

if TYPE_CHECKING:
    from pathlib import Path

    from mission.simulation import Sample

__all__ = ["summary_table", "trial_record", "value_at", "variant_label", "write_record"]


def trial_record(trial: Trial, config: MissionConfig, wall_time_s: float) -> dict[str, Any]:
    """The JSON record of a simulated mission."""
    r = trial.result
    return {
        "planner": trial.planner.value,
        "seed": trial.seed,
        "weeds": trial.world.n_weeds,
        "stop_reason": r.stop_reason,
        "wall_time_s": wall_time_s,
        "false_positives": r.false_positives,
        "entropy_unit": "nats",
        "samples": [dataclasses.asdict(s) for s in r.samples],
        "replans": [dataclasses.asdict(p) for p in r.replans],
        "path": [{"time_s": t, "x_m": x, "y_m": y, "altitude_m": h} for t, x, y, h in r.path],
        "weed_positions_m": trial.world.positions_m.tolist(),
        "config": config_to_dict(config),
    }


def write_record(out: Path, record: dict[str, Any]) -> Path:
    """Write ``out/record.json`` atomically (a reader never sees half a file)."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / "record.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(record, indent=1), encoding="utf-8")
    os.replace(tmp, path)
    return path


def value_at(samples: list[Sample], key: str, t: float) -> float:
    """The metric's value at mission time ``t`` (the last sample at or before it)."""
    times = np.array([s.time_s for s in samples])
    i = int(np.searchsorted(times, t, side="right")) - 1
    return float(getattr(samples[max(i, 0)], key))


def summary_table(trial: Trial, config: MissionConfig) -> str:
    r = trial.result
    s = r.samples
    budget = config.simulation.budget_s
    marks = [t for t in (100.0, 200.0, 300.0) if t <= budget] or [budget]
    if budget not in marks:
        marks.append(budget)
    plan_t = [p.planning_time_s for p in r.replans]
    evals = sum(p.evaluations for p in r.replans)
    rows = [
        ("planner", f"{trial.planner.value} ({variant_label(trial, config)})"),
        ("field", f"{config.field.width_m:g} x {config.field.height_m:g} m at "
                  f"{config.field.resolution_m:g} m, {trial.world.n_weeds} weeds, "
                  f"seed {trial.seed}"),
        *[(f"entropy at {t:g} s", f"{value_at(s, 'entropy', t):.1f} nats") for t in marks],
        ("entropy at start", f"{s[0].entropy:.1f} nats"),
        ("classification rate (end)", f"{s[-1].classification_rate:.3f}"),
        ("F2 (end)", f"{s[-1].f2:.3f}"),
        ("measurements", f"{len(s) - 1}"),
        ("replans", f"{len(r.replans)}"),
        ("planning time per replan",
         f"median {np.median(plan_t):.2f} s, max {np.max(plan_t):.2f} s" if plan_t else "-"),
        ("objective evaluations", f"{evals}"),
        ("false positives", _false_positives(r.false_positives, config)),
        ("ended", r.stop_reason),
    ]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"  {k:<{width}}  {v}" for k, v in rows)


def _false_positives(count: int, config: MissionConfig) -> str:
    """The realised false-positive cells, and the cap they were drawn under."""
    sim = config.simulation
    if sim.false_positive_cap is None or sim.false_positive_scope.value == "none":
        return f"{count} cells (no cap)"
    return f"{count} cells (cap {sim.false_positive_cap} per {sim.false_positive_scope.value})"


def variant_label(trial: Trial, config: MissionConfig) -> str:
    if trial.planner is PlannerKind.LAWNMOWER:
        return "coverage"
    if trial.planner is PlannerKind.RIG_TREE:
        return "RIG-tree, receding horizon"
    return f"{config.planner.objective.value}, {config.planner.optimizer.value} CMA-ES"


