"""Figure and table of a deep-level (Fig. 6) figure from its finished runs: ``reproduce fig6|fig6-reference|...``
and ``plot fig6|...``; ``plot fig6 --in-progress`` draws runs still training (``<figure>-progress``), up to the
evaluations every seed of an arm has, for watching a long run.

Four panels against ``total_step`` (the shaped arm's curve is shifted by its upper levels' steps, as the paper's),
the lengths' as mean ± std over seeds clipped to the possible lengths [1, time limit]:

(a) the greedy evaluation length of the **acting** member (``active_length_mean``): for "DQN + our RS" the shaped
    learner's own greedy policy ρ̂^{b*}_0, the curve the paper plots; for plain DQN its one network;
(b) the greedy evaluation length of the **output** member (``length_mean``): the passive learner of Algorithm 1 for
    the shaped arm (our method's output), the one network again for plain DQN;
(c) the length of the training episodes (the paper's caption says "training episode lengths"), averaged per
    evaluation interval;
(d) the greedy success rate of both members, mean over seeds: what a length stands for (a greedy episode that
    ends before the time limit need not have reached the goal, one at the limit did not).

The table has one row per experiment and member: the first ``total_step`` at which the greedy success rate, averaged
over seeds, is ≥ 95% (and per seed, on that seed's own evaluations), the final success rate from ``final.csv`` (the
final evaluation's ``final_episodes`` greedy episodes per seed and member: the curves' 2 episodes per evaluation are
too few for a final number), the late success rate (the mean over each seed's last ``LATE_EVALUATIONS``
evaluations: a DQN's greedy policy can break in the last few thousand steps and mend again, so one final checkpoint
can misstate what a seed learned), and how many training episodes reached the goal or the automaton's failure sink.
"""

from __future__ import annotations

import csv
import sys
import warnings
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from multinav.arm_comparison import BASELINES, baselines_of, comparison_markdown, comparison_rows
from multinav.config import ConfigError, check, read_yaml
from multinav.evaluation import atomic_write_text, read_csv
from multinav.figures import COMPARED, check_figure_run, figure_experiments
from multinav.experiment import load_experiment
from multinav.levels import DEEP, first_logged_step, is_deep
from multinav.metrics import SUCCESS_CRITERION, first_step, succeeded
from multinav.plots import band, seed_runs, table_csv

#: Members as logged: (name in the table, prefix of the evaluation.csv columns, member of final.csv).
MEMBERS = {"pair": [("active", "active_", "active"), ("passive", "", "passive")],
           "single": [("single", "", "single")]}
#: Evaluations per seed that the late success rate averages: Fig. 6's last 100k steps (every 5000, 2 episodes each).
LATE_EVALUATIONS = 20


@dataclass
class DeepRun:
    """The logs of one seed's deep (bottom) level."""

    seed: int
    evaluation: list[dict]
    episodes: list[dict]
    final: list[dict]
    offset: int  # total_step − step: the upper levels' steps


@dataclass
class Arm:
    """One experiment of the figure: its runs and what they are."""

    name: str
    label: str
    pair: bool  # an active and a passive member: Algorithm 1's (shaped), or a tandem's (algorithm.tandem)
    time_limit: int
    episodes: int  # greedy episodes per evaluation
    runs: list[DeepRun]


def read_final(path: Path) -> list[dict]:
    """final.csv: one row per member (its name, then numbers)."""
    with open(path, newline="") as f:
        return [{k: v if k == "member" else float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def load_arm(exp, runs: str = "all", directory: Path | None = None) -> Arm | None:
    """The runs of a deep experiment: ``all`` finished (a missing one is an error naming the command that trains
    it), the ``finished`` ones only, or every ``started`` one (an evaluation logged at its deep level, finished or
    not); None if there is none. ``directory``: where its runs are (``seed<S>/``), if not ``exp.run_dir``'s."""
    check(runs in ("all", "finished", "started"), "runs", f"must be all, finished or started, got {runs!r}")
    level = exp.levels[-1]
    loaded = []
    for seed in exp.run_seeds:
        run_dir = exp.run_dir(seed) if directory is None else directory / f"seed{seed}"
        logs = run_dir / "logs" / level.name
        finished = (run_dir / "finished.json").is_file()
        if runs == "all":
            check(finished, str(run_dir), "not finished: run `python -m multinav reproduce <figure>` (it resumes "
                  "what is missing)" if directory is None else "not finished (--in-progress draws it as it is)")
        elif not (finished or (runs == "started" and (logs / "evaluation.csv").is_file())):
            continue
        if directory is None:
            check_figure_run(exp, seed)
        evaluation = read_csv(logs / "evaluation.csv")
        check(bool(evaluation), str(logs / "evaluation.csv"), "has no rows")
        final = read_final(logs / "final.csv") if (logs / "final.csv").exists() else []
        loaded.append(DeepRun(seed, evaluation, read_csv(logs / "episodes.csv"), final,
                              int(evaluation[0]["total_step"] - evaluation[0]["step"])))
    if not loaded:
        return None
    shaped = level.shaping is not None
    pair = level.algorithm.members(shaped) == 2
    kind = "DQN + our RS" if shaped else "Dueling DQN + a passive DQN (tandem)" if pair else "Dueling DQN"
    return Arm(exp.name, f"{kind} ({exp.name}, {len(loaded)} seed{'s' if len(loaded) != 1 else ''})", pair, level.env.time_limit,
               level.evaluation.episodes, loaded)


def _stack(arm: Arm, column: str) -> tuple[np.ndarray, np.ndarray]:
    """(total_step [T], values [seeds, T]) of an evaluation column, on the evaluations every seed has."""
    common = min(len(run.evaluation) for run in arm.runs)
    steps = np.array([row["total_step"] for row in arm.runs[0].evaluation[:common]], dtype=float)
    return steps, np.array([[row[column] for row in run.evaluation[:common]] for run in arm.runs], dtype=float)


def training_lengths(arm: Arm) -> tuple[np.ndarray, np.ndarray]:
    """Mean training-episode length per evaluation interval (episodes ending in it), [seeds, T]."""
    steps, _ = _stack(arm, "length_mean")
    edges = np.concatenate([[-np.inf], steps[1:]]) if len(steps) > 1 else np.array([-np.inf])
    rows = []
    for run in arm.runs:
        ends = np.array([e["step"] + run.offset for e in run.episodes], dtype=float)
        lengths = np.array([e["length"] for e in run.episodes], dtype=float)
        bins = np.searchsorted(edges, ends, side="left") - 1  # window (edges[i], edges[i+1]] → i
        means = np.full(len(steps), np.nan)
        for i in range(1, len(steps)):
            inside = bins == i
            means[i] = lengths[inside].mean() if inside.any() else np.nan
        rows.append(means)
    return steps[1:], np.array(rows)[:, 1:]


def first_reaching(steps: np.ndarray, success: np.ndarray) -> int | None:
    step = first_step(steps, succeeded(success))
    return None if step is None else int(step)


def late_success(run: DeepRun, column: str) -> float:
    """Mean greedy success over the run's last ``LATE_EVALUATIONS`` evaluations after step 0."""
    late = [row[column] for row in run.evaluation if row["step"] > 0][-LATE_EVALUATIONS:]
    return float(np.mean(late)) if late else float("nan")


def common_step(arms: list[Arm]) -> int:
    """The level step every run of every arm has trained to (its last training episode's end): training counts
    compared at the same experience, as runs in progress are at different steps."""
    return min(int(run.episodes[-1]["step"]) if run.episodes else 0 for arm in arms for run in arm.runs)


def table_rows(arms: list[Arm]) -> list[dict]:
    rows = []
    common = common_step(arms)
    for arm in arms:
        for member, prefix, final_member in MEMBERS["pair" if arm.pair else "single"]:
            steps, success = _stack(arm, f"{prefix}success_rate")
            finals = [next((r["success_rate"] for r in run.final if r["member"] == final_member), None)
                      for run in arm.runs]
            late = [late_success(run, f"{prefix}success_rate") for run in arm.runs]
            episodes = [len(run.episodes) for run in arm.runs]
            goals = [sum(int(e["success"]) for e in run.episodes) for run in arm.runs]
            sinks = [sum(int(e["sink"]) for e in run.episodes) for run in arm.runs]
            rows.append({
                "experiment": arm.name, "member": member, "seeds": len(arm.runs),
                "evaluated_to": int(steps[-1]),  # total_step of the last evaluation every seed has
                "first_mean_success_95": first_reaching(steps, success.mean(axis=0)),
                "first_success_95_per_seed": " ".join(str(first_reaching(steps, s) or "never") for s in success),
                "final_success_mean": float(np.mean(finals)) if None not in finals else None,
                "final_success_per_seed": " ".join("-" if f is None else f"{f:.2f}" for f in finals),
                "late_success_mean": float(np.mean(late)),
                "late_success_per_seed": " ".join(f"{x:.2f}" for x in late),
                "final_episodes": next((int(r["episodes"]) for r in arm.runs[0].final), None),
                "training_goal_episodes": f"{sum(goals)}/{sum(episodes)}",
                "training_goal_per_seed": " ".join(map(str, goals)),
                "training_sink_share": sum(sinks) / max(sum(episodes), 1),
                "common_step": common,
                "training_goal_by_common_step": " ".join(
                    str(sum(int(e["success"]) for e in run.episodes if e["step"] <= common)) for run in arm.runs),
            })
    return rows


def table_markdown(rows: list[dict]) -> str:
    head = ("| experiment | member | seeds | evaluated to (total_step) | first mean success ≥ 95% (total_step) "
            "| per seed | final success "
            f"(mean) | per seed | success over the last {LATE_EVALUATIONS} evaluations (mean) | per seed "
            "| training episodes reaching the goal | per seed | training episodes in the sink "
            f"| reaching the goal by level step {rows[0]['common_step'] if rows else '-'}, per seed |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        final = "-" if r["final_success_mean"] is None else f"{r['final_success_mean']:.2f}"
        lines.append(f"| {r['experiment']} | {r['member']} | {r['seeds']} | {r['evaluated_to']} "
                     f"| {r['first_mean_success_95'] or 'never'} "
                     f"| {r['first_success_95_per_seed']} | {final} | {r['final_success_per_seed']} "
                     f"| {r['late_success_mean']:.2f} | {r['late_success_per_seed']} "
                     f"| {r['training_goal_episodes']} | {r['training_goal_per_seed']} "
                     f"| {100 * r['training_sink_share']:.1f}% | {r['training_goal_by_common_step']} |")
    finals = {r["final_episodes"] for r in rows if r["final_episodes"]}
    lines.append("")
    final = (f"{', '.join(map(str, sorted(finals)))} greedy episodes per seed and member after training" if finals
             else "none yet (no run has finished)")
    lines.append(f"Success criterion: greedy success rate ≥ {SUCCESS_CRITERION:.0%} (per evaluation: the config's "
                 f"episodes); final success: {final}. Members: active = the shaped learner that acts (the paper's plotted "
                 "ρ̂^{b*}_0; in a tandem, on the true reward), passive = Algorithm 1's output (a tandem's passive learner), "
                 "single = plain DQN.")
    return "\n".join(lines) + "\n"


def draw(name: str, arms: list[Arm], out: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8.0, 16.0), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(4, 1)
    panels = [("active_length_mean", "(a) acting member's greedy evaluation (the paper's curve)"),
              ("length_mean", "(b) output member's greedy evaluation (passive: Algorithm 1's output)")]
    for ax, (column, title) in zip(axes[:2], panels):
        for arm in arms:
            steps, values = _stack(arm, column)
            mean, low, high = band(values, "std", (1.0, float(arm.time_limit)))
            line, = ax.plot(steps, mean, label=arm.label)
            ax.fill_between(steps, low, high, color=line.get_color(), alpha=0.2, linewidth=0)
        ax.set(title=title, xlabel="environment steps (shaped arm: shifted by its upper levels' steps)",
               ylabel=f"greedy length (mean of {'/'.join(sorted({str(a.episodes) for a in arms}))} episodes)")
        ax.legend(fontsize="small")
    ax = axes[2]
    for arm in arms:
        steps, values = training_lengths(arm)
        with warnings.catch_warnings():  # an interval in which no seed ended an episode stays a gap (NaN)
            warnings.simplefilter("ignore", RuntimeWarning)
            mean, std = np.nanmean(values, axis=0), np.nanstd(values, axis=0)
        line, = ax.plot(steps, mean, label=arm.label)
        ax.fill_between(steps, np.maximum(mean - std, 1.0), np.minimum(mean + std, arm.time_limit),
                        color=line.get_color(), alpha=0.2, linewidth=0)
    ax.set(title="(c) training episode length (ε-greedy acting member), mean per evaluation interval",
           xlabel="environment steps", ylabel="training episode length")
    ax.legend(fontsize="small")
    ax = axes[3]  # what the lengths stand for
    for arm in arms:
        steps, values = _stack(arm, "active_success_rate")
        line, = ax.plot(steps, values.mean(axis=0), label=f"{arm.label}, acting")
        if arm.pair:
            ax.plot(steps, _stack(arm, "success_rate")[1].mean(axis=0), color=line.get_color(), linestyle="--",
                    label=f"{arm.label}, output (passive)")
    ax.set(title="(d) greedy success rate (mean over seeds)", ylim=(-0.03, 1.03),
           xlabel="environment steps (shaped arm: shifted by its upper levels' steps)",
           ylabel="share of greedy episodes reaching the goal")
    ax.legend(fontsize="small")
    fig.suptitle(f"{name}: mean ± std over seeds, clipped to [1, time limit]")
    out.mkdir(parents=True, exist_ok=True)
    for suffix in ("png", "pdf"):
        fig.savefig(out / f"{name}.{suffix}", dpi=120, metadata={"CreationDate": None} if suffix == "pdf" else None)


def plot_deep_figure(figure: str, experiments: list, destination: Path, in_progress: bool = False,
                     seed: int | None = None) -> int:
    """Figure and table of a deep figure's experiments (plus, for ablations, their base figure's) into
    ``destination``; everything is read before anything is written. Every run must be finished, unless
    ``in_progress``: then the runs started so far are drawn, as ``<figure>-progress`` (the table says up to which
    total_step; its final columns are empty for runs that are not finished). ``seed``: the base figure's runs from
    that seed on, as the experiments'."""
    experiments = list(experiments)
    if figure in COMPARED:
        experiments = figure_experiments(COMPARED[figure], experiments[0].out, seed) + experiments
    name = f"{figure}-progress" if in_progress else figure
    # Only experiments whose bottom level is deep are arms (fig6 also holds its upper levels' tabular experiment).
    experiments = [exp for exp in experiments if is_deep(exp.levels[-1])]
    try:
        arms = [arm for arm in (load_arm(exp, "started" if in_progress else "all") for exp in experiments)
                if arm is not None]
        if not arms:
            return not_evaluated_yet(figure, experiments)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    write_deep_figure(name, arms, Path(destination))
    if figure in BASELINES:  # in progress: the runs finished so far (the comparison needs final.csv)
        finished = [arm for arm in (load_arm(exp, "finished") for exp in experiments) if arm is not None] \
            if in_progress else arms
        rows = comparison_rows(finished, baselines_of(figure, finished))
        if rows:
            markdown = comparison_markdown(rows)
            atomic_write_text(Path(destination) / f"{name}-comparison.md", markdown)
            atomic_write_text(Path(destination) / f"{name}-comparison.csv", table_csv(rows))
            print(f"{name}: each arm against its baseline\n{markdown}")
    return 0


def not_evaluated_yet(figure: str, experiments: list, directories: list[Path] | None = None) -> int:
    """``--in-progress`` before the first evaluation is logged: the runs train as they should, so it is no error;
    it says what it waits for, writes nothing and exits 0 (check for the figure's file to tell). No run started at
    all is an error: nothing trains there. ``directories``: where each experiment's runs are, if not its
    ``run_dir``."""
    where = directories or [None] * len(experiments)
    runs = [exp.run_dir(seed) if directory is None else directory / f"seed{seed}"
            for exp, directory in zip(experiments, where) for seed in exp.run_seeds]
    started = sum((run / "run.yaml").is_file() for run in runs)
    out = Path(experiments[0].out)  # made absolute by load_experiment: shown as typed, if under the working dir
    out = out.relative_to(Path.cwd()) if out.is_relative_to(Path.cwd()) else out
    check(started > 0, figure, f"no run started under {out}: `python -m multinav reproduce {figure}"
          f"{'' if out == Path('outputs') else f' --out {out}'}` trains them")  # a directory given holds runs
    steps = sorted({first_logged_step(exp.levels[-1]) for exp in experiments})
    print(f"{figure}: nothing drawn yet: {started} of {len(runs)} runs started, none has logged an evaluation of "
          f"its deep level; the first are logged with its first checkpoint, at level step "
          f"{' or '.join(map(str, steps))} (a shaped run trains its upper levels first)")
    return 0


def directory_experiment(directory: Path):
    """The experiment whose runs an output directory holds (every ``seed*/`` in it, each with its run.yaml), for
    those seeds; None if its runs' bottom level is not deep (or it holds no runs)."""
    runs = seed_runs(directory, None)
    record = runs[0] / "run.yaml" if runs else None
    if record is None or not record.is_file():  # not runs: plots.py's reading of the directory says what is wrong
        return None
    raw = read_yaml(record)
    levels = (raw.get("levels") if isinstance(raw, dict) else None) or [{}]
    if ((levels[-1] or {}).get("algorithm") or {}).get("kind") not in DEEP:
        return None
    exp = load_experiment(str(record))
    seeds = [int(run.name[4:]) for run in runs]
    return replace(exp, seeds=seeds, seed=seeds[0], runs=len(seeds))


def write_deep_figure(name: str, arms: list[Arm], destination: Path) -> None:
    """``<destination>/<name>.png``, ``.pdf`` and its table (``-table.md``, ``-table.csv``)."""
    rows = table_rows(arms)
    draw(name, arms, destination)
    markdown = table_markdown(rows)
    atomic_write_text(destination / f"{name}-table.md", markdown)
    atomic_write_text(destination / f"{name}-table.csv", table_csv(rows))
    print(f"{name}: {destination / name}.png, .pdf\n{markdown}")
