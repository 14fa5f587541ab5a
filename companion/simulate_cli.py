"""``weedscout simulate``: one simulated mission over a seeded field, with its record and figure."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from companion.config import load_mission_config
from companion.plots import plot_mission
from mission.config import MissionConfig, config_to_dict
from mission.errors import ConfigError
from mission.experiment import PlannerKind, Trial, run_trial
from mission.field import Field
from mission.objectives import Objective
from mission.planner import Optimizer
from mission.simulation import Sample

__all__ = ["add_parser", "parse_field", "positive", "run", "trial_record", "write_record"]


def parse_field(text: str) -> tuple[float, float]:
    """``"50"`` or ``"60x40"`` (metres, east by north)."""
    parts = text.lower().split("x")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected W or WxH in metres, got {text!r}") from None
    if len(values) not in (1, 2) or not all(v > 0 for v in values):
        raise argparse.ArgumentTypeError(f"expected W or WxH with positive sizes, got {text!r}")
    return (values[0], values[-1])


def positive(kind: type) -> Any:
    """An argparse type: ``kind(text)``, which must be > 0."""

    def parse(text: str) -> Any:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a {kind.__name__}, got {text!r}") from None
        if not value > 0:
            raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
        return value

    return parse


def add_common_options(p: argparse.ArgumentParser) -> None:
    """Options shared by the commands that simulate missions."""
    p.add_argument("--config", type=Path, help="TOML file with any other setting")
    p.add_argument("--objective", choices=[o.value for o in Objective],
                   help="global viewpoint objective (default: time-varying)")
    p.add_argument("--optimizer", choices=[o.value for o in Optimizer],
                   help="CMA-ES variant (default: global)")
    p.add_argument("--budget-s", type=positive(float), help="mission time budget (default 300)")
    p.add_argument("--field-m", type=parse_field, metavar="W[xH]",
                   help="field size in metres (default 50x50)")
    p.add_argument("--resolution-m", type=positive(float), help="map cell size (default 0.5)")
    p.add_argument("--charge-planning-time", action="store_true", default=None,
                   help="hover while planning and take planning time from the budget")


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "simulate",
        help="fly one simulated mission over a seeded field",
        description="Simulate one mission (paper's set-up by default) and write DIR/record.json "
        "and DIR/mission.png.",
    )
    p.add_argument("--planner", choices=[k.value for k in PlannerKind], default="ipp")
    add_common_options(p)
    p.add_argument("--seed", type=int, default=0, help="field and mission seed (default 0)")
    p.add_argument("--weeds", type=int, help="number of weeds (default: 50 to 250 from the seed)")
    p.add_argument("--out", type=Path, help="output directory (default runs/simulate-SEED)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def config_from_args(args: argparse.Namespace) -> MissionConfig:
    """The configuration file's settings, overridden by the command-line options given."""
    config = load_mission_config(args.config)
    planner = config.planner
    if args.objective is not None:
        planner = dataclasses.replace(planner, objective=Objective(args.objective))
    if args.optimizer is not None:
        planner = dataclasses.replace(planner, optimizer=Optimizer(args.optimizer))
    f = config.field
    width, height = args.field_m if args.field_m else (f.width_m, f.height_m)
    field = Field(width, height, args.resolution_m or f.resolution_m)
    sim = config.simulation
    if args.budget_s is not None:
        sim = dataclasses.replace(sim, budget_s=args.budget_s)
    if args.charge_planning_time:
        sim = dataclasses.replace(sim, charge_planning_time=True)
    return config.replace(planner=planner, field=field, simulation=sim)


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
        ("planner", f"{trial.planner.value} ({_variant(trial, config)})"),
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
        ("false positives", f"{r.false_positives}"),
        ("ended", r.stop_reason),
    ]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"  {k:<{width}}  {v}" for k, v in rows)


def _variant(trial: Trial, config: MissionConfig) -> str:
    if trial.planner is PlannerKind.LAWNMOWER:
        return "coverage"
    if trial.planner is PlannerKind.RIG_TREE:
        return "RIG-tree, receding horizon"
    return f"{config.planner.objective.value}, {config.planner.optimizer.value} CMA-ES"


def run(args: argparse.Namespace) -> int:
    try:
        config = config_from_args(args)
    except ConfigError as exc:
        print(f"weedscout simulate: error: {exc}", file=sys.stderr)
        return 2
    if args.weeds is not None and args.weeds < 0:
        print("weedscout simulate: error: --weeds must be >= 0", file=sys.stderr)
        return 2
    out: Path = args.out or Path("runs") / f"simulate-{args.seed}"
    budget = config.simulation.budget_s
    bar = None if args.quiet else _progress_bar(budget, f"{args.planner} seed {args.seed}")

    def progress(t: float, sample: Sample) -> None:
        if bar is not None:
            bar.n = min(t, budget)
            bar.set_postfix_str(f"H={sample.entropy:.0f} rate={sample.classification_rate:.2f}",
                                refresh=False)
            bar.refresh()

    started = time.perf_counter()
    try:
        trial = run_trial(config, args.seed, args.planner, args.weeds, time.perf_counter,
                          progress)
    except ConfigError as exc:
        print(f"weedscout simulate: error: {exc}", file=sys.stderr)
        return 2
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - started
    record = trial_record(trial, config, wall)
    record_path = write_record(out, record)
    assert trial.result.final_map is not None
    figure = plot_mission(
        out / "mission.png",
        trial.result.final_map.probabilities(),
        (config.field.width_m, config.field.height_m),
        record["samples"][1:] and record["samples"],
        trial.result.path,
        trial.result.truth,
        title=f"{args.planner} ({_variant(trial, config)}), seed {args.seed}",
    )
    print(summary_table(trial, config))
    print(f"  wall time                  {wall:.1f} s")
    print(f"record: {record_path}\nfigure: {figure}")
    return 0


def _progress_bar(total: float, desc: str) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="s", file=sys.stderr, mininterval=0.5,
                bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.0f}/{total:.0f} s mission "
                           "[{elapsed}<{remaining}{postfix}]")
