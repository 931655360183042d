"""``python -m multinav tune --params tune_configs/<file>.yaml``: a grid search over any config keys × seeds.

A tune config names a base experiment, a grid of dotted keys (the ``--set`` syntax) with their values, the seeds
of every grid point and the ranking metric. Every (grid point, seed) is a run of the experiment ``<tune name>-p<i>``
and all of them go through one Ray Tune session (within the experiment's ``max_concurrent`` CPUs). The points are
then ranked on the bottom level's exact evaluations, as in the paper's own searches (appendix, "Hyper-parameter
selection"), and the ranking is printed and saved as ``<out>/<tune name>-ranking.{csv,md}``.
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import yaml

from multinav.config import ConfigError, check, from_dict
from multinav.evaluation import atomic_write_text, read_csv
from multinav.hierarchy import ExperimentConfig, check_levels, load_experiment

#: metric → (description, lower is better)
METRICS = {
    "steps_to_optimum": "median over seeds of the first total_step within tolerance of the optimum (never = ∞)",
    "final_gap": "mean over seeds of the last exact gap (exact − optimal)/optimal",
    "gap_area": "mean over seeds of the area under max(0, exact/optimal − 1) over total_step",
    "final_length": "mean over seeds of the last greedy evaluation length",
}


@dataclass
class TuneConfig:
    """A grid search: base experiment, grid of dotted keys, seeds per point, ranking metric."""

    experiment: str  # path of the base experiment YAML
    grid: dict  # dotted key → list of values (cartesian product of all keys)
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2])  # seeds of every grid point
    metric: Literal["steps_to_optimum", "final_gap", "gap_area", "final_length"] = "steps_to_optimum"  # lower wins
    tolerance: float = 0.05  # relative gap to the optimum counted as converged (steps_to_optimum)
    set: list[str] = field(default_factory=list)  # fixed overrides applied to every point (dotted.key=value)
    out: str | None = None  # output root; null = the base experiment's

    def validate(self, where: str) -> None:
        check(bool(self.grid), f"{where}grid", "must name at least one key")
        for key, values in self.grid.items():
            check(isinstance(values, list) and bool(values), f"{where}grid.{key}", "must be a non-empty list")
        check(bool(self.seeds), f"{where}seeds", "must list at least one seed")
        check(self.tolerance >= 0, f"{where}tolerance", f"must be ≥ 0, got {self.tolerance}")


def load_tune(path: str) -> tuple[str, TuneConfig, list[tuple[dict, ExperimentConfig]]]:
    """The tune config and one experiment per grid point, all validated before anything runs."""
    file = Path(path)
    check(file.is_file(), path, "no such file")
    try:
        raw = yaml.safe_load(file.read_text())
    except yaml.YAMLError as err:
        raise ConfigError(path, f"not valid YAML: {err}".splitlines()[0]) from None
    cfg = from_dict(TuneConfig, raw, "")
    name = file.stem
    keys = list(cfg.grid)
    points = []
    for i, values in enumerate(itertools.product(*(cfg.grid[k] for k in keys))):
        point = dict(zip(keys, values))
        # JSON is YAML: each value goes through the same parser as a --set value.
        overrides = [*cfg.set, *(f"{k}={json.dumps(v)}" for k, v in point.items()),
                     f"name={name}-p{i}", f"seeds={list(cfg.seeds)}"]
        if cfg.out is not None:
            overrides.append(f"out={cfg.out}")
        exp = load_experiment(cfg.experiment, overrides)
        check_levels(exp)
        points.append((point, exp))
    return name, cfg, points


def score(exp: ExperimentConfig, tolerance: float) -> dict[str, float]:
    """Every metric of one grid point, over its seeds' bottom-level evaluation.csv."""
    level = exp.levels[-1].name
    hits, gaps, areas, lengths = [], [], [], []
    for seed in exp.run_seeds:
        path = exp.run_dir(seed) / "logs" / level / "evaluation.csv"
        if not path.exists():
            continue  # a failed run: it has no score
        rows = read_csv(path)
        steps = np.array([r["total_step"] for r in rows], dtype=float)
        lengths.append(rows[-1]["length_mean"])
        if "exact_length" not in rows[-1]:
            continue
        exact = np.array([r["exact_length"] for r in rows])
        optimal = rows[-1]["optimal_length"]
        within = np.flatnonzero(exact <= (1 + tolerance) * optimal)
        hits.append(steps[within[0]] if len(within) else math.inf)
        gaps.append((exact[-1] - optimal) / optimal)
        areas.append(float(np.trapezoid(np.maximum(0.0, exact / optimal - 1.0), steps)))
    nan = math.nan
    return {"runs": len(lengths), "steps_to_optimum": float(np.median(hits)) if hits else nan,
            "seeds_within": int(np.sum(np.isfinite(hits))), "final_gap": float(np.mean(gaps)) if gaps else nan,
            "gap_area": float(np.mean(areas)) if areas else nan,
            "final_length": float(np.mean(lengths)) if lengths else nan}


def rank(points: list[tuple[dict, ExperimentConfig]], cfg: TuneConfig) -> list[dict]:
    rows = [{"point": exp.name, **{k: v for k, v in point.items()}, **score(exp, cfg.tolerance)}
            for point, exp in points]
    # NaN (no finished run) ranks last, after ∞ (never converged); ties (e.g. all ∞) go to the smaller final gap.
    def key(row: dict) -> tuple:
        return tuple(x for m in (cfg.metric, "final_gap") for x in (math.isnan(row[m]), row[m]))
    return sorted(rows, key=key)


def ranking_markdown(rows: list[dict], cfg: TuneConfig) -> str:
    columns = list(rows[0])
    lines = [f"ranked by {cfg.metric} (lower is better): {METRICS[cfg.metric]}", "",
             "| rank | " + " | ".join(columns) + " |", "|---" * (len(columns) + 1) + "|"]
    for i, row in enumerate(rows, 1):
        cells = [f"{v:.4g}" if isinstance(v, float) else str(v) for v in row.values()]
        lines.append(f"| {i} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def tune_command(path: str, address: str | None) -> int:
    from multinav.runs import run_experiments

    name, cfg, points = load_tune(path)
    exps = [exp for _, exp in points]
    print(f"{name}: {len(points)} grid points × {len(cfg.seeds)} seeds = {len(points) * len(cfg.seeds)} runs")
    run_experiments(exps, address=address)
    rows = rank(points, cfg)
    out = Path(exps[0].out)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(out / f"{name}-ranking.csv", buf.getvalue())
    markdown = ranking_markdown(rows, cfg)
    atomic_write_text(out / f"{name}-ranking.md", markdown)
    print(markdown)
    return 0
