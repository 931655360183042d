"""Figures and tables of the paper's experiments from run outputs: ``python -m multinav plot <targets>``.

A target is an experiment's output directory (``outputs/rooms8-shaped``, holding ``seed*/``) or a figure name
(``fig2a``, ``fig2b``, ``fig3``, ``fig4``): every ``experiments/<figure>/*.yaml`` is then one curve, whose runs are
``<outputs>/<the yaml's name>/seed*/``. A curve is the bottom level's greedy evaluation (``length_mean`` of
``logs/<last level of run.yaml>/evaluation.csv``) against ``total_step``, which already counts the upper levels'
steps (the paper's shifted curves), as the mean over seeds with a band: ± std, or a 95% bootstrap CI of the mean.
The dashed line is the level's exact optimum. Fig. 3 adds the paper's bottom panel: the discounted training return
each agent observes per episode (``episodes.csv`` ``return_active``, i.e. the shaped return of a shaped learner).

Each target also gets a table, one row per curve, from the exact evaluations: the first ``total_step`` at which
``exact_length ≤ (1 + tolerance)·optimal_length`` (median and quartiles over the seeds that got there), the final
exact gap (exact − optimal)/optimal and the area under the gap curve max(0, exact/optimal − 1) over total_step.

Every target is read and checked before anything is written: bad input raises ``ConfigError(<target>, <what>)``.
"""

from __future__ import annotations

import argparse
import csv
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from multinav.config import ConfigError, check
from multinav.evaluation import atomic_write_text

FIGURES = ("fig2a", "fig2b", "fig3", "fig4")
#: Figures with the bottom panel of training returns (paper Fig. 3).
RETURN_PANEL = ("fig3",)
EVALUATION_COLUMNS = ("total_step", "length_mean", "success_rate")
#: Logged by levels with a known model (tabular): the exact evaluation the convergence table is based on.
EXACT_COLUMNS = ("exact_length", "optimal_length")
#: Without a known model (the deep level), a seed has converged once its greedy episodes succeed this often.
SUCCESS_CRITERION = 0.95
BOOTSTRAP_RESAMPLES, BOOTSTRAP_SEED = 1000, 0
X_LABEL = "environment steps (shifted by the abstraction's)"
Y_LABEL = "episode length (greedy, 10 episodes)"


@dataclass
class Curve:
    """One experiment's runs, aligned on their shared total_step grid."""

    name: str  # experiment name (legend, table row)
    steps: np.ndarray  # [T] total_step of every evaluation, identical across seeds
    length: np.ndarray  # [seeds, T] greedy length_mean
    success: np.ndarray  # [seeds, T] greedy success_rate
    exact: np.ndarray | None  # [seeds, T] exact expected length of the greedy policy; None without a known model
    optimal: np.ndarray | None  # [seeds] exact optimal length; None without a known model
    returns: np.ndarray | None = None  # [seeds, N] training return_active of the first N episodes common to all seeds


# ====================================================================================================== reading
def experiments_dir(figure: str) -> Path:
    """``experiments/<figure>`` relative to the working directory, else to the repository of this package."""
    here = Path("experiments") / figure
    return here if here.is_dir() else Path(__file__).resolve().parent.parent / "experiments" / figure


def resolve_target(target: str, outputs_root: str) -> tuple[str, list[tuple[str, Path]]]:
    """The output name of a target and its curves as (experiment name, output directory)."""
    if target in FIGURES:
        folder = experiments_dir(target)
        files = sorted(folder.glob("*.yaml"))
        check(bool(files), target, f"no experiment files experiments/{target}/*.yaml in the working directory "
              f"or in {folder.parent.parent}")
        curves = []
        for file in files:
            raw = yaml.safe_load(file.read_text())
            name = raw.get("name") if isinstance(raw, dict) else None
            check(isinstance(name, str) and bool(name), target, f"{file} has no experiment name")
            curves.append((name, Path(outputs_root) / name))
        return target, curves
    path = Path(target)
    check(path.is_dir(), target, f"neither a figure ({', '.join(FIGURES)}) nor an experiment output directory")
    name = path.resolve().name
    return name, [(name, path)]


def read_columns(path: Path, columns: tuple[str, ...], target: str, exact: bool = False) -> dict[str, np.ndarray]:
    """The columns of a CSV; with ``exact``, also the exact-evaluation ones when the file has an optimum."""
    check(path.is_file(), target, f"{path}: no such file")
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        if exact and "optimal_length" in (reader.fieldnames or []):
            columns = columns + EXACT_COLUMNS
        missing = [c for c in columns if c not in (reader.fieldnames or [])]
        check(not missing, target, f"{path} lacks the column(s) {', '.join(missing)}")
        rows = list(reader)
    check(bool(rows), target, f"{path} has no rows")
    try:
        return {c: np.array([float(row[c]) for row in rows]) for c in columns}
    except (TypeError, ValueError):
        raise ConfigError(target, f"{path} has a non-numeric value in {', '.join(columns)}") from None


def bottom_level(run: Path, target: str) -> str:
    """The last level of the run's run.yaml: the one the curve shows."""
    record = run / "run.yaml"
    check(record.is_file(), target, f"{record}: no such file")
    raw = yaml.safe_load(record.read_text())
    levels = raw.get("levels") if isinstance(raw, dict) else None
    check(isinstance(levels, list) and bool(levels) and isinstance(levels[-1], dict)
          and isinstance(levels[-1].get("name"), str), target, f"{record} lists no named levels")
    return levels[-1]["name"]


def load_curve(name: str, directory: Path, target: str, with_returns: bool = False) -> Curve:
    check(directory.is_dir(), target, f"{directory}: no such directory (has {name} been trained?)")
    runs = sorted((p for p in directory.glob("seed*") if p.is_dir() and p.name[4:].isdigit()),
                  key=lambda p: int(p.name[4:]))
    check(bool(runs), target, f"{directory} has no runs (seed*/)")
    evaluations, returns = [], []
    for run in runs:
        logs = run / "logs" / bottom_level(run, target)
        evaluations.append(read_columns(logs / "evaluation.csv", EVALUATION_COLUMNS, target, exact=True))
        if with_returns:
            returns.append(read_columns(logs / "episodes.csv", ("return_active",), target)["return_active"])
    steps = evaluations[0]["total_step"]
    for run, evaluation in zip(runs[1:], evaluations[1:]):
        other = evaluation["total_step"]
        # Means over seeds are taken per evaluation: every seed must be evaluated at the same steps.
        check(np.array_equal(other, steps), target,
              f"{name}: seeds have different total_step grids ({runs[0].name}: {len(steps)} evaluations "
              f"{steps[0]:g}..{steps[-1]:g}; {run.name}: {len(other)} evaluations {other[0]:g}..{other[-1]:g})")
    known = {"exact_length" in e for e in evaluations}
    check(len(known) == 1, target, f"{name}: some seeds have an exact evaluation and some do not")
    exact = known.pop()
    curve = Curve(name, steps, np.stack([e["length_mean"] for e in evaluations]),
                  np.stack([e["success_rate"] for e in evaluations]),
                  np.stack([e["exact_length"] for e in evaluations]) if exact else None,
                  np.array([e["optimal_length"][-1] for e in evaluations]) if exact else None)
    if with_returns:
        common = min(len(r) for r in returns)
        curve.returns = np.stack([r[:common] for r in returns])
    return curve


# ====================================================================================================== statistics
def band(values: np.ndarray, ci: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean over seeds (axis 0) and its band: ± std, or the 95% percentile bootstrap CI of the mean."""
    mean = values.mean(axis=0)
    if ci == "std":
        std = values.std(axis=0)
        return mean, mean - std, mean + std
    n = len(values)
    rng = np.random.default_rng(BOOTSTRAP_SEED)  # fixed: the same outputs give the same figure
    picks = rng.integers(0, n, size=(BOOTSTRAP_RESAMPLES, n))
    # Each resample as seed weights: [resamples, seeds] @ [seeds, T], without a [resamples, seeds, T] copy.
    weights = np.zeros((BOOTSTRAP_RESAMPLES, n))
    np.add.at(weights, (np.arange(BOOTSTRAP_RESAMPLES)[:, None], picks), 1.0 / n)
    low, high = np.percentile(weights @ values, [2.5, 97.5], axis=0)
    return mean, low, high


def summarize(curve: Curve, tolerance: float) -> dict:
    """One table row: steps until converged, final exact gap (%), area under the gap curve.

    Converged: within tolerance of the exact optimum; without a known model (deep level), greedy success ≥ 95%
    (and no gap columns)."""
    if curve.exact is None:
        within, criterion = curve.success >= SUCCESS_CRITERION, f"success >= {SUCCESS_CRITERION:g}"
    else:
        within, criterion = curve.exact <= (1.0 + tolerance) * curve.optimal[:, None], f"exact <= (1+{tolerance:g})·optimal"
    hits = np.array([curve.steps[row.argmax()] for row in within if row.any()])
    q25, median, q75 = (float(q) for q in np.percentile(hits, [25, 50, 75])) if len(hits) else (None, None, None)
    row = {"curve": curve.name, "seeds": len(curve.length), "reached": len(hits),
           "steps_median": median, "steps_q25": q25, "steps_q75": q75, "final_gap_percent": None, "gap_area": None}
    if curve.exact is not None:
        gap = np.maximum(0.0, curve.exact / curve.optimal[:, None] - 1.0)
        row["final_gap_percent"] = float(100.0 * np.mean((curve.exact[:, -1] - curve.optimal) / curve.optimal))
        row["gap_area"] = float(np.trapezoid(gap, curve.steps, axis=1).mean())
    return {**row, "criterion": criterion}


def table_csv(rows: list[dict]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
    writer.writeheader()
    writer.writerows({k: "" if v is None else v for k, v in row.items()} for row in rows)
    return buf.getvalue()


def table_markdown(rows: list[dict], tolerance: float) -> str:
    tol = f"{100 * tolerance:g}%"
    if all(row["gap_area"] is not None for row in rows):
        steps, reached = f"steps to within {tol} of the optimum", f"seeds within {tol}"
    else:  # some curves have no known model: each row's criterion is spelled out in its cell
        steps, reached = "steps to convergence", "seeds converged"
    lines = [f"| curve | {steps}: median [IQR] | {reached} | final exact gap | area under the gap curve |",
             "|---|---|---|---|---|"]
    for row in rows:
        steps = "never" if row["steps_median"] is None else \
            f"{row['steps_median']:.0f} [{row['steps_q25']:.0f}, {row['steps_q75']:.0f}]"
        if row["gap_area"] is None:  # no known model: the criterion is the greedy success rate
            steps, gap, area = f"{steps} (success ≥ {100 * SUCCESS_CRITERION:g}%)", "-", "-"
        else:
            gap, area = f"{row['final_gap_percent']:.2f}%", f"{row['gap_area']:.4g}"
        lines.append(f"| {row['curve']} | {steps} | {row['reached']}/{row['seeds']} seeds | {gap} | {area} |")
    return "\n".join(lines) + "\n"


# ====================================================================================================== drawing
def draw(name: str, curves: list[Curve], ci: str, out: Path) -> None:
    """``<out>/<name>.png`` and ``.pdf``: lengths over steps, and for Fig. 3 the training returns below."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    with_returns = curves[0].returns is not None
    fig = Figure(figsize=(7.0, 8.0 if with_returns else 4.5), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(2 if with_returns else 1, 1, squeeze=False)[:, 0]
    band_label = "± std over seeds" if ci == "std" else "95% bootstrap CI of the mean"
    top = axes[0]
    for curve in curves:
        mean, low, high = band(curve.length, ci)
        line, = top.plot(curve.steps, mean, label=curve.name)
        top.fill_between(curve.steps, low, high, color=line.get_color(), alpha=0.25, linewidth=0)
    for optimum in sorted({round(float(c.optimal.mean()), 6) for c in curves if c.optimal is not None}):
        top.axhline(optimum, linestyle="--", color="black", linewidth=1, label=f"exact optimum {optimum:.2f}")
    top.set(xlabel=X_LABEL, ylabel=Y_LABEL, title=f"{name} (band: {band_label})")
    top.legend()
    if with_returns:
        bottom = axes[1]
        for curve in curves:
            mean, low, high = band(curve.returns, ci)
            episodes = np.arange(len(mean))
            line, = bottom.plot(episodes, mean, linewidth=0.8, label=curve.name)
            bottom.fill_between(episodes, low, high, color=line.get_color(), alpha=0.25, linewidth=0)
        bottom.set(xlabel="training episode", ylabel="discounted training return observed by the agent")
        bottom.legend()
    out.mkdir(parents=True, exist_ok=True)
    for suffix in ("png", "pdf"):
        # No creation date: the same outputs give byte-identical files.
        fig.savefig(out / f"{name}.{suffix}", dpi=150, metadata={"CreationDate": None} if suffix == "pdf" else None)


# ====================================================================================================== command
def plot_command(targets: list[str], out: str | None, ci: str = "std", tolerance: float = 0.05,
                 outputs_root: str = "outputs", together: str | None = None) -> int:
    """Figure and table of every target (or one figure ``together`` of all); everything is read and checked before
    the first file is written."""
    check(ci in ("std", "bootstrap"), "--ci", f"must be std or bootstrap, got {ci!r}")
    check(tolerance >= 0.0, "--tolerance", f"must be ≥ 0, got {tolerance}")
    check(together is None or ("/" not in together and bool(together)), "--together",
          f"must be a plain figure name, got {together!r}")
    figures = []
    for target in targets:
        name, sources = resolve_target(target, outputs_root)
        with_returns = target in RETURN_PANEL
        figures.append((name, [load_curve(curve, directory, target, with_returns) for curve, directory in sources]))
    if together is not None:
        figures = [(together, [curve for _, curves in figures for curve in curves])]
    out_dir = Path(out) if out is not None else Path(outputs_root) / "figures"
    for name, curves in figures:
        rows = [summarize(curve, tolerance) for curve in curves]
        draw(name, curves, ci, out_dir)
        markdown = table_markdown(rows, tolerance)
        atomic_write_text(out_dir / f"{name}-table.csv", table_csv(rows))
        atomic_write_text(out_dir / f"{name}-table.md", markdown)
        print(f"{name}: {out_dir / name}.png, .pdf\n{markdown}")
    return 0


def add_plot_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("targets", nargs="+", metavar="TARGET",
                        help=f"experiment output directories (e.g. outputs/rooms8-shaped) or figure names "
                        f"({', '.join(FIGURES)}: one curve per experiments/<figure>/*.yaml)")
    parser.add_argument("--out", metavar="DIR", help="where figures and tables go (default: <outputs>/figures)")
    parser.add_argument("--ci", choices=["std", "bootstrap"], default="std",
                        help=f"band: mean ± std over seeds, or a 95%% bootstrap CI of the mean "
                        f"({BOOTSTRAP_RESAMPLES} resamples, fixed seed) (default std)")
    parser.add_argument("--tolerance", type=float, default=0.05,
                        help="relative gap to the exact optimum counted as converged, for the table (default 0.05)")
    parser.add_argument("--together", metavar="NAME", help="draw every target's curves in one figure NAME (e.g. "
                        "fig6 from outputs/office-dqn-shaped outputs/office-dqn)")
    parser.add_argument("--outputs", default="outputs", metavar="DIR",
                        help="root of the run outputs, where a figure's experiments are found (default outputs)")
