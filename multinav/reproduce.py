"""``python -m multinav reproduce <figure|tabular>``: train every missing run of a figure's curves, then plot it.

A figure's curves are its ``experiments/<figure>/*.yaml``; an experiment shared by two figures (Fig. 3's "ours" is
Fig. 2b's) is trained once. All runs of all requested figures go through one call of
:func:`multinav.runs.run_experiments` (tabular runs in this command's workers, deep ones in one Ray Tune session).
Figures and tables go next to the runs, ``<out>/figures/``, unless ``--figures DIR`` says otherwise (the committed
ones were made with ``--figures experiments/results``).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from multinav.deep_plots import plot_deep_figure
from multinav.figures import DEEP_FIGURES, FIGURES, figure_experiments
from multinav.hierarchy import check_levels
from multinav.plot_command import plot_command
from multinav.runs import run_experiments

TABULAR = FIGURES  # the four tabular figures: fig2a, fig2b, fig3, fig4


def reproduce(figure: str, out: str, figures_dir: str | None, address: str | None, seed: int | None = None) -> int:
    """``seed``: every experiment's runs from that seed on, as many as it has: another sample of the figure (the
    same seeds give the same runs, bit for bit, deep ones too)."""
    start = time.time()
    figures = list(TABULAR) if figure == "tabular" else [figure]
    experiments = {}
    for fig in figures:
        for exp in figure_experiments(fig, out, seed):
            experiments.setdefault(exp.name, exp)
    for exp in experiments.values():
        check_levels(exp)
    total = sum(len(exp.run_seeds) for exp in experiments.values())
    print(f"reproduce {figure}: {len(experiments)} experiments, {total} runs")
    results = run_experiments(list(experiments.values()), address=address)
    failed = total - sum(len(r) for r in results.values())
    if failed:
        print(f"reproduce {figure}: {failed} run(s) failed, nothing plotted; re-run the same command to retry them",
              file=sys.stderr)
        return 1
    # Next to the runs by default: the committed experiments/results change only when asked for (--figures).
    destination = Path(figures_dir) if figures_dir is not None else Path(out) / "figures"
    if figure in DEEP_FIGURES:
        code = plot_deep_figure(figure, list(experiments.values()), destination, seed=seed)
    else:
        code = plot_command(figures, str(destination), outputs_root=out, seed=seed)
    print(f"reproduce {figure}: {time.time() - start:.1f} s wall, figures and tables in {destination}")
    return code
