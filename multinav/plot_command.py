"""``python -m multinav plot <targets>``: the tabular figures (:mod:`multinav.plots`) and the deep ones
(:mod:`multinav.deep_plots`) from run outputs; every target is read and checked before anything is written."""

from __future__ import annotations

import argparse
from pathlib import Path

from multinav.config import check
from multinav.deep_plots import (directory_experiment, load_arm, not_evaluated_yet, plot_deep_figure,
                                 write_deep_figure)
from multinav.evaluation import atomic_write_text
from multinav.figures import DEEP_FIGURES, FIGURES, figure_experiments
from multinav.metrics import TOLERANCE
from multinav.plots import (BOOTSTRAP_RESAMPLES, RETURN_PANEL, Source, check_finished, draw, figure_sources,
                            load_curve, summarize, table_csv, table_markdown)


def plot_command(targets: list[str], out: str | None, ci: str = "bootstrap", tolerance: float = TOLERANCE,
                 outputs_root: str = "outputs", together: str | None = None, in_progress: bool = False,
                 deep_figure: bool = False, seed: int | None = None) -> int:
    """A figure and table per figure name, one of all the directories among the targets (or one figure
    ``together`` of everything); everything is read and checked before the first file is written. A deep-level
    figure (fig6, ...) is drawn alone, by :func:`multinav.deep_plots.plot_deep_figure` (``in_progress``: from the
    runs still training too); ``deep_figure``: the directories (deep runs only) as such a figure; ``seed``: a
    figure's runs from that seed on (:func:`figure_experiments`)."""
    deep = [t for t in targets if t in DEEP_FIGURES]
    check(not deep or len(targets) == 1, "plot", f"a deep-level figure ({', '.join(deep)}) is plotted alone")
    destination = Path(out) if out is not None else Path(outputs_root) / "figures"
    if deep:
        return plot_deep_figure(deep[0], figure_experiments(deep[0], outputs_root, seed), destination, in_progress,
                                seed)
    check(together is None or ("/" not in together and bool(together)), "--together",
          f"must be a plain figure name, got {together!r}")
    if deep_figure:  # output directories of deep runs as one figure like fig6's (both members of a pair)
        experiments = {}
        for target in targets:
            experiments[Path(target)] = exp = directory_experiment(Path(target)) if Path(target).is_dir() else None
            check(exp is not None, target, "not an output directory of a deep level's runs (--deep)")
        arms = [load_arm(exp, "started" if in_progress else "all", path) for path, exp in experiments.items()]
        if not any(arms):
            return not_evaluated_yet("plot", list(experiments.values()), list(experiments))
        name = together or "_vs_".join(path.resolve().name for path in experiments)
        write_deep_figure(f"{name}-progress" if in_progress else name, [a for a in arms if a], destination)
        return 0
    check(not in_progress, "--in-progress", f"only for a deep-level figure ({', '.join(DEEP_FIGURES)}, or "
          "--deep)")
    check(ci in ("std", "bootstrap"), "--ci", f"must be std or bootstrap, got {ci!r}")
    check(tolerance >= 0.0, "--tolerance", f"must be ≥ 0, got {tolerance}")
    figures, overlaid = [], []
    for target in targets:
        if target in FIGURES:
            sources = figure_sources(target, outputs_root, seed)
            check_finished(target, sources, outputs_root, seed)
            with_returns = target in RETURN_PANEL
            figures.append((target, [load_curve(source, target, with_returns) for source in sources]))
        else:
            path = Path(target)
            check(path.is_dir(), target, f"neither a figure ({', '.join(FIGURES + DEEP_FIGURES)}) nor an "
                  "experiment output directory")
            overlaid.append(load_curve(Source(path.resolve().name, path), target))
    if overlaid:
        figures.append(("_vs_".join(c.name for c in overlaid), overlaid))
    if together is not None:
        figures = [(together, [curve for _, curves in figures for curve in curves])]
    for name, curves in figures:
        rows = [summarize(curve, tolerance) for curve in curves]
        draw(name, curves, ci, destination)
        markdown = table_markdown(rows, tolerance)
        atomic_write_text(destination / f"{name}-table.csv", table_csv(rows))
        atomic_write_text(destination / f"{name}-table.md", markdown)
        print(f"{name}: {destination / name}.png, .pdf\n{markdown}")
    return 0


def add_plot_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("targets", nargs="+", metavar="TARGET",
                        help=f"figure names ({', '.join(FIGURES)}, or one of {', '.join(DEEP_FIGURES)} "
                        "alone: one curve per experiments/<figure>/*.yaml; every "
                        "run of each must be finished in --outputs, else the error names the reproduce command that "
                        "trains them) or experiment output directories (e.g. outputs/rooms8-shaped outputs/rooms8-q: "
                        "overlaid in one figure)")
    parser.add_argument("--out", metavar="DIR", help="where figures and tables go (default: <outputs>/figures)")
    parser.add_argument("--ci", choices=["std", "bootstrap"], default="bootstrap",
                        help=f"band: a 95%% bootstrap CI of the mean ({BOOTSTRAP_RESAMPLES} resamples, fixed seed), "
                        "or mean ± std over seeds clipped to [optimum, episode limit] (default bootstrap)")
    parser.add_argument("--tolerance", type=float, default=TOLERANCE,
                        help="relative gap to the exact optimum counted as converged, for the table (default "
                        f"{TOLERANCE:g})")
    parser.add_argument("--together", metavar="NAME", help="draw every target's curves in one figure NAME (e.g. "
                        "fig6 from outputs/office-dqn-shaped outputs/office-dqn)")
    parser.add_argument("--deep", action="store_true",
                        help="the targets (output directories of deep runs) as one figure like fig6's: both members "
                        "of an active/passive pair, training episode lengths, its table (--together names it)")
    parser.add_argument("--in-progress", action="store_true",
                        help="a deep-level figure (or --deep) from the runs still training too, as "
                        "<figure>-progress (the table "
                        "says up to which total_step every seed has evaluations; before the first is logged it says "
                        "at which level step it comes, draws nothing and exits 0)")
    parser.add_argument("--outputs", default="outputs", metavar="DIR",
                        help="root of the run outputs, where a figure's experiments are found (default outputs)")
    parser.add_argument("--seed", type=int, metavar="S", help="a figure's runs from seed S on, as many as each "
                        "experiment has (the sample `reproduce FIGURE --seed S` trained; default: the configs' seeds)")
