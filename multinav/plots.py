"""Figures and tables of the paper's experiments from run outputs: ``python -m multinav plot <targets>``.

The tabular figures' curves and tables (:mod:`multinav.plot_command` is the command over these and the deep figures'
of :mod:`multinav.deep_plots`). A target is a figure name (``fig2a``, ``fig2b``, ``fig3``, ``fig4``) or an
experiment's output directory
(``outputs/rooms8-shaped``, holding ``seed*/``). A figure name is one figure whose curves are its
``experiments/<figure>/*.yaml``: it needs every run of each (``<outputs>/<the yaml's name>/seed<S>/`` finished, for
the yaml's seeds), and names the command that trains the missing ones (``python -m multinav reproduce <figure>``).
The directories among the targets are overlaid in one figure (every ``seed*/`` each holds), ``--together NAME``
draws all targets in one figure. With ``--deep`` directories of deep runs make a figure like Fig. 6's instead
(:mod:`multinav.deep_plots`: both members of an active/passive pair, the training episodes), of every seed each
holds.

A curve is the bottom level's greedy evaluation (``length_mean`` of ``logs/<last level of run.yaml>/evaluation.csv``)
against ``total_step``, which already counts the upper levels' steps (the paper's shifted curves), as the mean over
seeds with a band that stays within possible values: a 95% bootstrap CI of the mean (default), or ± std clipped to
[optimum, episode limit]. The legend names the method in the paper's words (from run.yaml), the experiment and its
number of seeds; the y label the greedy episodes per evaluation (from run.yaml). The dashed line is the level's exact
optimum. Fig. 3 adds the paper's bottom panel: the discounted training return each agent observes per episode
(``episodes.csv`` ``return_active``, i.e. the shaped return of a shaped learner).

Each figure also gets a table, one row per curve, from the exact evaluations: the first ``total_step`` at which
``exact_length ≤ (1 + tolerance)·optimal_length`` and the ``total_step`` from which it stays so until the end (median
and quartiles over the seeds that got, or stayed, there), the final exact gap (exact − optimal)/optimal and the area
under the gap curve max(0, exact/optimal − 1) over total_step. Without a known model (the deep level) the criterion
is the greedy success rate ≥ 95%, and there are no gap columns.

Every target is read and checked before anything is written: bad input raises ``ConfigError(<target>, <what>)``.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from multinav.config import ConfigError, check, read_yaml
from multinav.figures import check_figure_run, experiments_dir, figure_experiments
from multinav.metrics import (SUCCESS_CRITERION, first_step, gap_area, relative_gap, stays_from, succeeded,
                              within_tolerance)
from multinav.run_store import is_finished

#: Figures with the bottom panel of training returns (paper Fig. 3).
RETURN_PANEL = ("fig3",)
EVALUATION_COLUMNS = ("step", "total_step", "length_mean", "success_rate")
#: Logged by levels with a known model (tabular): the exact evaluation the convergence table is based on.
EXACT_COLUMNS = ("exact_length", "optimal_length")
BOOTSTRAP_RESAMPLES, BOOTSTRAP_SEED = 1000, 0
#: The paper's names of the learners (legends of Figs. 2–4, 6).
METHODS = {"q_learning": "Q-learning", "delayed_q": "Delayed Q-learning", "dqn": "Dueling DQN"}


@dataclass
class Curve:
    """One experiment's runs, aligned on their shared total_step grid."""

    name: str  # experiment output directory name (table row)
    method: str  # the learner and its shaping in the paper's words (legend)
    steps: np.ndarray  # [T] total_step of every evaluation, identical across seeds
    length: np.ndarray  # [seeds, T] greedy length_mean
    success: np.ndarray  # [seeds, T] greedy success_rate
    exact: np.ndarray | None  # [seeds, T] exact expected length of the greedy policy; None without a known model
    optimal: np.ndarray | None  # [seeds] exact optimal length; None without a known model
    shift: float = 0.0  # total_step − step: the upper levels' training steps the curve is shifted by
    episodes: int = 0  # greedy episodes per evaluation
    time_limit: int = 0  # episode limit of the bottom level: the longest possible greedy length
    returns: np.ndarray | None = None  # [seeds, N] training return_active of the first N episodes common to all seeds

    def label(self, over_steps: bool = True) -> str:
        """Legend entry; against environment steps it says the shift of a curve with upper levels."""
        seeds = len(self.length)
        shifted = f", shifted by the upper levels' {self.shift:g} steps" if self.shift and over_steps else ""
        return f"{self.method} — {self.name}, {seeds} seed{'s' if seeds != 1 else ''}{shifted}"


@dataclass
class Source:
    """Where a curve's runs are: its directory and, for a figure's curve, the experiment file and seeds it needs."""

    name: str
    directory: Path
    experiment: Path | None = None  # experiments/<figure>/<name>.yaml
    seeds: list[int] | None = None  # the runs the figure needs; None: every seed*/ of the directory
    unfinished: tuple[int, ...] = ()  # those of them without finished.json


# ====================================================================================================== reading
def figure_sources(figure: str, outputs_root: str, seed: int | None = None) -> list[Source]:
    """The curves of a paper figure: one per ``experiments/<figure>/*.yaml``, with the seeds that yaml runs (from
    ``seed`` on, if given: :func:`figure_experiments`)."""

    folder = experiments_dir(figure)
    files = sorted(folder.glob("*.yaml"))
    check(bool(files), figure, f"no experiment files experiments/{figure}/*.yaml in the working directory "
          f"or in {folder.parent.parent}")
    sources = []
    for file, exp in zip(files, figure_experiments(figure, outputs_root, seed)):
        for s in exp.run_seeds:
            check_figure_run(exp, s)
        sources.append(Source(exp.name, Path(outputs_root) / exp.name, file, exp.run_seeds,
                              tuple(s for s in exp.run_seeds if not is_finished(exp, s))))
    return sources


def check_finished(figure: str, sources: list[Source], outputs_root: str, seed: int | None = None) -> None:
    """Refuse a figure whose runs are not all finished, naming them and the command that trains them."""
    missing = []
    for source in sources:
        seeds = source.unfinished
        if seeds:
            which = f"seed {seeds[0]}" if len(seeds) == 1 else f"{len(seeds)} seeds {seeds[0]}..{seeds[-1]}"
            missing.append(f"{source.directory} ({which} of {source.experiment})")
    out = "" if Path(outputs_root) == Path("outputs") else f" --out {outputs_root}"
    out += "" if seed is None else f" --seed {seed}"
    check(not missing, figure, f"needs runs that are not finished: {'; '.join(missing)}. "
          f"`python -m multinav reproduce {figure}{out}` trains just those, then plots")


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


@dataclass
class RunInfo:
    """What a run's run.yaml says about the curve it makes."""

    level: str  # the bottom level: the one the curve shows
    method: str
    episodes: int
    time_limit: int


def method_name(levels: list[dict]) -> str:
    """The bottom level's learner and shaping in the paper's words, with what sets it apart: Delayed-Q's ε1, the
    edges an abstraction adds to or removes from the map (the paper's wrong abstractions)."""
    bottom = levels[-1]
    algorithm = bottom.get("algorithm") or {}
    method = METHODS.get(algorithm.get("kind"), str(algorithm.get("kind")))
    if algorithm.get("kind") == "delayed_q":
        method += f" (ε1 = {algorithm.get('epsilon1'):g})"
    shaping = bottom.get("shaping")
    if shaping:
        method += " + return-invariant RS" if shaping.get("return_invariant") else " + RS (ours)"
    for level in levels[:-1]:
        env = level.get("env") or {}
        for key, sign in (("add_edges", "+"), ("remove_edges", "−")):
            if env.get(key):
                method += f", abstraction {sign} " + ", ".join("–".join(map(str, edge)) for edge in env[key])
    return method


def describe_run(run: Path, target: str) -> RunInfo:
    record = run / "run.yaml"
    check(record.is_file(), target, f"{record}: no such file")
    raw = read_yaml(record)
    levels = raw.get("levels") if isinstance(raw, dict) else None
    check(isinstance(levels, list) and bool(levels) and all(isinstance(level, dict) for level in levels)
          and isinstance(levels[-1].get("name"), str), target, f"{record} is damaged: it lists no named levels")
    bottom = levels[-1]
    sections = [bottom.get(key) or {} for key in ("evaluation", "env")]
    check(all(isinstance(section, dict) for section in sections), target,
          f"{record}: level {bottom['name']!r} is damaged (its evaluation or env is not a mapping)")
    episodes, time_limit = sections[0].get("episodes"), sections[1].get("time_limit")
    check(isinstance(episodes, int) and isinstance(time_limit, int), target,
          f"{record} is damaged: level {bottom['name']!r} has no evaluation.episodes or env.time_limit")
    return RunInfo(bottom["name"], method_name(levels), episodes, time_limit)


def seed_runs(directory: Path, seeds: list[int] | None) -> list[Path]:
    if seeds is not None:
        return [directory / f"seed{s}" for s in seeds]
    return sorted((p for p in directory.glob("seed*") if p.is_dir() and p.name[4:].isdigit()),
                  key=lambda p: int(p.name[4:]))


def load_curve(source: Source, target: str, with_returns: bool = False) -> Curve:
    name, directory = source.name, source.directory
    check(directory.is_dir(), target, f"{directory}: no such directory (has {name} been trained?)")
    runs = seed_runs(directory, source.seeds)
    check(bool(runs), target, f"{directory} has no runs (seed*/)")
    # A figure's runs were checked by check_finished, naming its reproduce command; a directory's are checked here.
    unfinished = [run.name for run in runs if not (run / "finished.json").is_file()]
    check(not unfinished, target, f"{directory}: {', '.join(unfinished)} not finished (no finished.json): plot "
          "draws finished runs; the command that trains them resumes them")
    evaluations, returns, infos = [], [], []
    for run in runs:
        info = describe_run(run, target)
        infos.append(info)
        logs = run / "logs" / info.level
        evaluations.append(read_columns(logs / "evaluation.csv", EVALUATION_COLUMNS, target, exact=True))
        if with_returns:
            returns.append(read_columns(logs / "episodes.csv", ("return_active",), target)["return_active"])
    check(len({(i.method, i.episodes, i.time_limit) for i in infos}) == 1, target,
          f"{name}: seeds differ in their method, evaluation episodes or episode limit")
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
    curve = Curve(name, infos[0].method, steps, np.stack([e["length_mean"] for e in evaluations]),
                  np.stack([e["success_rate"] for e in evaluations]),
                  np.stack([e["exact_length"] for e in evaluations]) if exact else None,
                  np.array([e["optimal_length"][-1] for e in evaluations]) if exact else None,
                  shift=float(steps[0] - evaluations[0]["step"][0]), episodes=infos[0].episodes,
                  time_limit=infos[0].time_limit)
    if with_returns:
        common = min(len(r) for r in returns)
        curve.returns = np.stack([r[:common] for r in returns])
    return curve


# ====================================================================================================== statistics
def band(values: np.ndarray, ci: str, bounds: tuple | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean over seeds (axis 0) and its band: the 95% percentile bootstrap CI of the mean, or ± std clipped to
    ``bounds`` (low, high: scalars or per-point arrays), widened where needed to keep the mean inside the band.
    A bootstrap CI of a mean never leaves the range of the seeds' values."""
    mean = values.mean(axis=0)
    if ci == "std":
        std = values.std(axis=0)
        low, high = (-np.inf, np.inf) if bounds is None else bounds
        return mean, np.maximum(mean - std, np.minimum(low, mean)), np.minimum(mean + std, np.maximum(high, mean))
    n = len(values)
    rng = np.random.default_rng(BOOTSTRAP_SEED)  # fixed: the same outputs give the same figure
    picks = rng.integers(0, n, size=(BOOTSTRAP_RESAMPLES, n))
    # Each resample as seed weights: [resamples, seeds] @ [seeds, T], without a [resamples, seeds, T] copy.
    weights = np.zeros((BOOTSTRAP_RESAMPLES, n))
    np.add.at(weights, (np.arange(BOOTSTRAP_RESAMPLES)[:, None], picks), 1.0 / n)
    low, high = np.percentile(weights @ values, [2.5, 97.5], axis=0)
    return mean, low, high


def length_bounds(curve: Curve) -> tuple[float, float]:
    """The possible greedy lengths: from the exact optimum (1 step without a known model) to the episode limit."""
    return (float(curve.optimal.mean()) if curve.optimal is not None else 1.0), float(curve.time_limit)


def quartiles(values: list[float]) -> tuple[float | None, float | None, float | None]:
    return tuple(float(q) for q in np.percentile(values, [25, 50, 75])) if values else (None, None, None)


def summarize(curve: Curve, tolerance: float) -> dict:
    """One table row: when each seed first converged and from when it stayed converged (median, quartiles, how many
    seeds), final exact gap (%), area under the gap curve.

    Converged: within tolerance of the exact optimum; without a known model (deep level), greedy success ≥ 95%
    (and no gap columns)."""
    if curve.exact is None:
        within, criterion = succeeded(curve.success), f"success >= {SUCCESS_CRITERION:g}"
    else:
        within = within_tolerance(curve.exact, curve.optimal[:, None], tolerance)
        criterion = f"exact <= (1+{tolerance:g})·optimal"
    first = [step for step in (first_step(curve.steps, row) for row in within) if step is not None]
    stays = [step for step in (stays_from(curve.steps, row) for row in within) if step is not None]
    row = {"curve": curve.name, "method": curve.method, "seeds": len(curve.length)}
    for key, hits in (("first", first), ("stays", stays)):
        q25, median, q75 = quartiles(hits)
        row.update({f"{key}_seeds": len(hits), f"{key}_median": median, f"{key}_q25": q25, f"{key}_q75": q75})
    row.update({"final_gap_percent": None, "gap_area": None})
    if curve.exact is not None:
        row["final_gap_percent"] = float(100.0 * np.mean(relative_gap(curve.exact[:, -1], curve.optimal)))
        row["gap_area"] = float(np.mean([gap_area(curve.steps, exact, optimal)
                                         for exact, optimal in zip(curve.exact, curve.optimal)]))
    return {**row, "criterion": criterion}


def table_csv(rows: list[dict]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
    writer.writeheader()
    writer.writerows({k: "" if v is None else v for k, v in row.items()} for row in rows)
    return buf.getvalue()


def table_markdown(rows: list[dict], tolerance: float) -> str:
    tol, success = f"{100 * tolerance:g}%", f"{100 * SUCCESS_CRITERION:g}%"
    known = [row["gap_area"] is not None for row in rows]
    if all(known):
        first, stays = f"first within {tol} of the optimum", f"stays within {tol} from"
    elif not any(known):
        first, stays = f"first with greedy success ≥ {success}", f"greedy success stays ≥ {success} from"
    else:  # some curves have no known model: their criterion is spelled out in their cells
        first, stays = "first converged", "stays converged from"
    lines = [f"| curve | method | {first}: median [IQR], seeds | {stays}: median [IQR], seeds | final exact gap "
             "| area under the gap curve |", "|---|---|---|---|---|---|"]
    for row in rows:
        cells = []
        for key in ("first", "stays"):
            cell = "never" if row[f"{key}_median"] is None else \
                f"{row[f'{key}_median']:.0f} [{row[f'{key}_q25']:.0f}, {row[f'{key}_q75']:.0f}]"
            if row["gap_area"] is None and any(known):
                cell += f" (success ≥ {success})"
            cells.append(f"{cell}, {row[f'{key}_seeds']}/{row['seeds']} seeds")
        if row["gap_area"] is None:
            gap, area = "-", "-"
        else:
            gap, area = f"{round(row['final_gap_percent'], 2) + 0.0:.2f}%", f"{row['gap_area']:.4g}"  # no -0.00%
        lines.append(f"| {row['curve']} | {row['method']} | {cells[0]} | {cells[1]} | {gap} | {area} |")
    return "\n".join(lines) + "\n"


# ====================================================================================================== drawing
def y_label(curves: list[Curve]) -> str:
    episodes = " or ".join(str(e) for e in sorted({c.episodes for c in curves}))
    return f"episode length, greedy\n(mean of {episodes} episodes per evaluation)"


def below(axes) -> None:
    """The legend under the axes (and their x label): long entries never hide a curve."""
    axes.legend(fontsize="small", loc="upper center", bbox_to_anchor=(0.5, -0.14), frameon=False)


def draw(name: str, curves: list[Curve], ci: str, out: Path) -> None:
    """``<out>/<name>.png`` and ``.pdf``: lengths over steps, and for Fig. 3 the training returns below."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    with_returns = all(c.returns is not None for c in curves)  # Fig. 3's panel, unless mixed with others
    fig = Figure(figsize=(8.0, 10.0 if with_returns else 5.5), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(2 if with_returns else 1, 1, squeeze=False)[:, 0]
    band_label = "mean ± std over seeds, clipped to the possible lengths" if ci == "std" else \
        "mean and 95% bootstrap CI of the mean over seeds"
    top = axes[0]
    for curve in curves:
        mean, low, high = band(curve.length, ci, length_bounds(curve))
        line, = top.plot(curve.steps, mean, label=curve.label())
        top.fill_between(curve.steps, low, high, color=line.get_color(), alpha=0.25, linewidth=0)
    for optimum in sorted({round(float(c.optimal.mean()), 6) for c in curves if c.optimal is not None}):
        top.axhline(optimum, linestyle="--", color="black", linewidth=1, label=f"exact optimum {optimum:.2f}")
    top.set(xlabel="environment steps", ylabel=y_label(curves), title=f"{name} ({band_label})")
    below(top)
    if with_returns:
        bottom = axes[1]
        for curve in curves:
            mean, low, high = band(curve.returns, ci, (curve.returns.min(axis=0), curve.returns.max(axis=0)))
            episodes = np.arange(len(mean))
            line, = bottom.plot(episodes, mean, linewidth=0.8, label=curve.label(over_steps=False))
            bottom.fill_between(episodes, low, high, color=line.get_color(), alpha=0.25, linewidth=0)
        bottom.set(xlabel="training episode", ylabel="discounted training return observed by the agent")
        below(bottom)
    out.mkdir(parents=True, exist_ok=True)
    for suffix in ("png", "pdf"):
        # No creation date: the same outputs give byte-identical files.
        fig.savefig(out / f"{name}.{suffix}", dpi=150, metadata={"CreationDate": None} if suffix == "pdf" else None)
