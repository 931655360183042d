"""``python -m multinav reproduce <figure|tabular>``: train every missing run of a figure's curves, then plot it.

A figure's curves are its ``experiments/<figure>/*.yaml``; an experiment shared by two figures (Fig. 3's "ours" is
Fig. 2b's) is trained once. All runs of all requested figures go through one Ray Tune session.
"""

from __future__ import annotations

import time
from pathlib import Path

from multinav.hierarchy import check_levels, load_experiment
from multinav.plots import FIGURES, experiments_dir, plot_command
from multinav.runs import run_experiments

TABULAR = FIGURES  # the four tabular figures: fig2a, fig2b, fig3, fig4


def reproduce(figure: str, out: str, figures_dir: str | None, address: str | None) -> int:
    start = time.time()
    figures = list(TABULAR) if figure == "tabular" else [figure]
    experiments = {}
    for fig in figures:
        for path in sorted(experiments_dir(fig).glob("*.yaml")):
            exp = load_experiment(str(path), [f"out={out}"])
            experiments.setdefault(exp.name, exp)
    for exp in experiments.values():
        check_levels(exp)
    total = sum(len(exp.run_seeds) for exp in experiments.values())
    print(f"reproduce {figure}: {len(experiments)} experiments, {total} runs")
    results = run_experiments(list(experiments.values()), address=address)
    failed = total - sum(len(r) for r in results.values())
    destination = figures_dir or str(experiments_dir(figures[0]).parent / "results")
    code = plot_command(figures, destination, outputs_root=out)
    print(f"reproduce {figure}: {time.time() - start:.1f} s wall, figures and tables in {Path(destination)}")
    return 1 if failed else code
