"""The figures this repository reproduces, and where each one's experiments are: one YAML per curve (tabular) or
arm (deep) in ``experiments/<figure>/``. :mod:`multinav.plots` draws the tabular ones, :mod:`multinav.deep_plots`
the deep ones; ``reproduce`` trains what a figure needs.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from multinav.experiment import load_experiment
from multinav.run_record import check_made_by

#: The tabular figures: Figs. 2a, 2b, 3 and 4 of the paper.
FIGURES = ("fig2a", "fig2b", "fig3", "fig4")
#: The deep-level figures: Fig. 6 at the paper's stated replay ratio, at the reference's realised one, the
#: ablations of the shaped arm at each, Fig. 6 as the reference ran it (one shaped learner, terminal timeouts), and
#: the timeouts × potential factorial with the whole potential (experiments/fig6-whole-potential/README.md).
DEEP_FIGURES = ("fig6", "fig6-reference", "fig6-ablations", "fig6-paper-ablations", "fig6-as-reference",
                "fig6-whole-potential")
#: Figures whose drawing also shows another figure's arms, for comparison (the ablations are read against their base).
COMPARED = {"fig6-ablations": "fig6-reference", "fig6-paper-ablations": "fig6"}


#: The repository this package is in: where relative paths of bundled configs are found from another directory.
REPOSITORY = Path(__file__).resolve().parent.parent


def in_repository(path: str | Path) -> Path:
    """A relative ``path`` from the working directory if it is there, else from :data:`REPOSITORY`."""
    path = Path(path)
    return path if path.is_absolute() or path.exists() or not (REPOSITORY / path).exists() else REPOSITORY / path


def experiments_dir(figure: str) -> Path:
    """``experiments/<figure>`` relative to the working directory, else to the repository of this package."""
    here = Path("experiments") / figure
    return here if here.is_dir() else REPOSITORY / "experiments" / figure


def figure_experiments(figure: str, out: str, seed: int | None = None) -> list:
    """The experiments of ``experiments/<figure>/*.yaml``, their runs under ``out``; ``seed``: as many runs as each
    has, from seed ``seed`` on (another sample of the figure: the same seeds give the same runs)."""
    paths = sorted(experiments_dir(figure).glob("*.yaml"))
    experiments = [load_experiment(str(path), out=out) for path in paths]
    if seed is None:
        return experiments
    return [replace(exp, seed=seed, runs=len(exp.run_seeds), seeds=None) for exp in experiments]


def check_figure_run(exp, seed: int) -> None:
    """A run drawn as one of a figure's curves was made by that curve's config as it is now (an edited experiment
    YAML would otherwise be drawn under its new name with the old runs, without a word)."""
    check_made_by(exp, seed, "restore the config that made it, or delete the run and let `reproduce` train it "
                  "with this one")
