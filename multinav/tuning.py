"""``python -m multinav tune --params tune_configs/<file>.yaml``: a grid search over any config keys × seeds.

A tune config names a base experiment, a grid of dotted keys (the ``--set`` syntax) with their values, the seeds
of every grid point and the ranking metric. Each grid point is the experiment ``<tune name>-<key>=<value>,...``
(named by its values, so inserting a value into the grid renames no other point) and each (point, seed) one Ray
Tune trial whose config is the point's swept keys and the seed, reporting its evaluations (in batches, which Tune's
files hold one result per evaluation); all of them go through one Tune session (files in ``<out>/.tune/<tune
name>``). The points are then ranked on the bottom level's exact
evaluations, as in the paper's own searches (appendix, "Hyper-parameter selection").

Only complete points are ranked: ``<out>/<tune name>-ranking.{csv,md}`` when every run finished; otherwise the
complete points go to ``<tune name>-ranking-partial.{csv,md}``, which lists the missing ones, the exit code is 1 and
an earlier complete ranking is left as it was (re-running the command resumes the missing runs). Ctrl-C ends the
command with 130 and writes no ranking.
"""

from __future__ import annotations

import csv
import hashlib
import io
import itertools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from multinav.config import ConfigError, check, check_name, check_seeds, check_writable_dir, from_dict, read_yaml
from multinav.evaluation import COLUMNS, atomic_write_text, read_csv
from multinav.experiment import ExperimentConfig, check_settable, load_experiment
from multinav.figures import REPOSITORY, in_repository
from multinav.hierarchy import check_levels
from multinav.metrics import TOLERANCE, first_step, gap_area, relative_gap, within_tolerance
from multinav.ray_session import check_ray
from multinav.run_store import is_finished
from multinav.runs import run_experiments

#: metric → (description, lower is better)
METRICS = {
    "steps_to_optimum": "median over seeds of the first total_step within tolerance of the optimum (never = ∞)",
    "final_gap": "mean over seeds of the last exact gap (exact − optimal)/optimal",
    "gap_area": "mean over seeds of the area under max(0, exact/optimal − 1) over total_step",
    "final_length": "mean over seeds of the last greedy evaluation length",
}
#: Experiment keys a tune config sets on every point itself: a --set of one of them would be overridden.
TUNE_KEYS = {"name": "the point's name", "seeds": "seeds", "seed": "seeds", "runs": "seeds", "out": "--out or out"}


@dataclass
class TuneConfig:
    """A grid search: base experiment, grid of dotted keys, seeds per point, ranking metric."""

    experiment: str  # path of the base experiment YAML
    grid: dict  # dotted key → list of values (cartesian product of all keys)
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2])  # seeds of every grid point
    metric: Literal["steps_to_optimum", "final_gap", "gap_area", "final_length"] = "steps_to_optimum"  # lower wins
    tolerance: float = TOLERANCE  # relative gap to the optimum counted as converged (steps_to_optimum)
    set: list[str] = field(default_factory=list)  # fixed overrides applied to every point (dotted.key=value)
    out: str | None = None  # output root; null = the base experiment's

    def validate(self, where: str) -> None:
        check(bool(self.grid), f"{where}grid", "must name at least one key")
        for key, values in self.grid.items():
            check(isinstance(values, list) and bool(values), f"{where}grid.{key}", "must be a non-empty list")
        check_seeds(self.seeds, f"{where}seeds")
        check(self.tolerance >= 0, f"{where}tolerance", f"must be ≥ 0, got {self.tolerance}")


def load_tune(path: str, out: str | None = None, overrides: list[str] = ()) -> tuple[str, TuneConfig, list[tuple[
        dict, ExperimentConfig]]]:
    """The tune config and one experiment per grid point, all validated before anything runs. ``out`` and
    ``overrides`` (``--out``, ``--set``) take precedence over the config's ``out`` and ``set``."""
    raw = read_yaml(path)
    check(not (isinstance(raw, dict) and ("levels" in raw or "base" in raw)), path, "is an experiment config "
          "(it has levels), not a tune config: train it with `train --params`, or name it as a tune config's "
          "`experiment` (tune_configs/ has examples)")
    cfg = from_dict(TuneConfig, raw, "")
    name = Path(path).stem
    check_name(name, f"{path}: the tune name (its file name)")
    for key in cfg.grid:
        check(key not in TUNE_KEYS, f"grid.{key}", f"is set by the tune config ({TUNE_KEYS.get(key)})")
        check_settable(key, "grid.")
    # The config's own `set` too: a key a grid point or the tune config assigns after it would silently win.
    for where, assignments in (("set: ", cfg.set), ("--set ", overrides)):
        for assignment in assignments:
            key = assignment.partition("=")[0]
            check(key not in cfg.grid, f"{where}{key}", "is swept by the grid: change the grid instead")
            check(key not in TUNE_KEYS, f"{where}{key}", f"is set by the tune config ({TUNE_KEYS.get(key)})")
            check_settable(assignment, where)
    if out is not None:
        cfg.out = out
    experiment = in_repository(cfg.experiment)
    check(experiment.is_file(), f"{path}: experiment", f"{cfg.experiment}: no such file (a relative path is read "
          f"from the working directory, else from {REPOSITORY})")
    keys = list(cfg.grid)
    points = []
    for values in itertools.product(*(cfg.grid[k] for k in keys)):
        point = dict(zip(keys, values))
        # JSON is YAML: each value goes through the same parser as a --set value.
        assignments = [*cfg.set, *overrides, *(f"{k}={json.dumps(v)}" for k, v in point.items()),
                       f"name={point_name(name, point)}", f"seeds={list(cfg.seeds)}", f"seed={cfg.seeds[0]}",
                       f"runs={len(cfg.seeds)}"]
        exp = load_experiment(str(experiment), assignments, out=cfg.out)
        check_levels(exp)
        points.append((point, exp))
    names = [exp.name for _, exp in points]
    repeated = sorted({n for n in names if names.count(n) > 1})
    check(not repeated, "grid", f"two points are both named {repeated[0] if repeated else ''!r}: make their values "
          "differ in text")
    return name, cfg, points


def point_name(tune_name: str, point: dict) -> str:
    """``<tune>-<key>=<value>,…`` with each key shortened to its shortest unique dotted suffix
    (``levels.grid.algorithm.m`` → ``m``); a name that would not be a plain directory name (too long, a value with
    '/') is ``<tune>-<hash of the values>`` instead, still the same for the same values."""
    keys = list(point)
    label = ",".join(f"{_short_key(k, keys)}={_text(v)}" for k, v in point.items())
    name = f"{tune_name}-{label}"
    try:
        check_name(name, "name")
    except ConfigError:
        digest = hashlib.sha256(json.dumps(point, sort_keys=True).encode()).hexdigest()[:12]
        name = f"{tune_name}-{digest}"
    return name


def _short_key(key: str, keys: list[str]) -> str:
    parts = key.split(".")
    for n in range(1, len(parts) + 1):
        suffix = ".".join(parts[-n:])
        if sum(1 for k in keys if k == suffix or k.endswith("." + suffix)) == 1:
            return suffix
    return key


def _text(value) -> str:
    return value if isinstance(value, str) else json.dumps(value, separators=(",", ":"))


def _hparam(value):
    """A swept value as a Tune config value: scalars as they are, lists and mappings as their text (TensorBoard's
    HParams take scalars, and Tune would read a list in a preset config as more keys)."""
    return value if value is None or isinstance(value, (bool, int, float, str)) else _text(value)


def score(exp: ExperimentConfig, tolerance: float) -> dict[str, float]:
    """Every metric of one grid point, over its seeds' bottom-level evaluation.csv."""
    level = exp.levels[-1].name
    hits, gaps, areas, lengths = [], [], [], []
    for seed in exp.run_seeds:
        path = exp.run_dir(seed) / "logs" / level / "evaluation.csv"
        if not path.exists():
            continue  # a failed run: it has no score
        rows = read_csv(path, COLUMNS)
        steps = np.array([r["total_step"] for r in rows], dtype=float)
        lengths.append(rows[-1]["length_mean"])
        if "exact_length" not in rows[-1]:
            continue
        exact = np.array([r["exact_length"] for r in rows])
        optimal = rows[-1]["optimal_length"]
        hit = first_step(steps, within_tolerance(exact, optimal, tolerance))
        hits.append(math.inf if hit is None else hit)
        gaps.append(relative_gap(exact[-1], optimal))
        areas.append(gap_area(steps, exact, optimal))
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


def ranking_markdown(rows: list[dict], cfg: TuneConfig, missing: list[str] = ()) -> str:
    lines = [f"ranked by {cfg.metric} (lower is better): {METRICS[cfg.metric]}", ""]
    if missing:
        lines[:0] = [f"PARTIAL: {len(missing)} grid point(s) not complete, not ranked: {', '.join(missing)}", ""]
    columns = list(rows[0])
    lines += ["| rank | " + " | ".join(columns) + " |", "|---" * (len(columns) + 1) + "|"]
    for i, row in enumerate(rows, 1):
        cells = [f"{v:.4g}" if isinstance(v, float) else str(v) for v in row.values()]
        lines.append(f"| {i} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_ranking(out: Path, stem: str, rows: list[dict], markdown: str) -> None:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(out / f"{stem}.csv", buf.getvalue())
    atomic_write_text(out / f"{stem}.md", markdown)


def _missing_runs(exp: ExperimentConfig) -> list[int]:

    return [seed for seed in exp.run_seeds if not is_finished(exp, seed)]


def tune_command(path: str, address: str | None = None, out: str | None = None, overrides: list[str] = ()) -> int:

    name, cfg, points = load_tune(path, out, overrides)
    root = Path(points[0][1].out)
    check_writable_dir(root, "--out" if out is not None else f"{path}: out")
    check_ray(address)
    exps = [exp for _, exp in points]
    print(f"{name}: {len(points)} grid point{'s' if len(points) != 1 else ''} × {len(cfg.seeds)} "
          f"seed{'s' if len(cfg.seeds) != 1 else ''} = {len(points) * len(cfg.seeds)} runs; "
          f"Tune's files (results, TensorBoard): {root / '.tune' / name}")
    # One trial per run, its config the point's swept keys and the seed (TensorBoard's HParams, ResultGrid).
    configs = {(exp.name, seed): {**{k: _hparam(v) for k, v in point.items()}, "seed": seed}
               for point, exp in points for seed in exp.run_seeds}
    run_experiments(exps, address=address, trial_configs=configs, session=name)

    missing = {exp.name: seeds for _, exp in points if (seeds := _missing_runs(exp))}
    complete = [(point, exp) for point, exp in points if exp.name not in missing]
    if not complete:
        print(f"{name}: no grid point is complete, nothing ranked; re-run the command to resume the missing runs")
        return 1
    rows = rank(complete, cfg)
    partial = [f"{point} (seeds {', '.join(map(str, seeds))})" for point, seeds in missing.items()]
    markdown = ranking_markdown(rows, cfg, partial)
    stem = f"{name}-ranking-partial" if partial else f"{name}-ranking"
    write_ranking(root, stem, rows, markdown)
    if not partial:
        for suffix in ("csv", "md"):  # a partial ranking of an earlier attempt is superseded
            (root / f"{name}-ranking-partial.{suffix}").unlink(missing_ok=True)
    print(markdown)
    if partial:
        print(f"{name}: partial ranking in {root / stem}.md; re-run the command to resume the missing runs")
        return 1
    return 0
