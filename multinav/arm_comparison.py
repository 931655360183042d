"""Each arm of a deep figure against the figure's baseline arm, seed by seed (``<figure>-comparison.md``/``.csv``).

Per seed of an arm, of its **acting** member (the network that chooses the actions: the one the paper plots, and
for an arm with one learner its output):

* ``learned``: the final greedy success (``final.csv``, the config's ``final_episodes``) is ≥ :data:`LEARNED`;
* ``first_95``: the first *level* step at which that seed's greedy success is ≥ 95% (never: +∞, ranked last);
* ``first_95_total``: the same first step in ``total_step``, the upper levels' steps counted (what a shaped run
  cost in all: the paper's shifted curves);
* ``goal_episodes``: training episodes that reached the goal by the level step every run of the two arms has
  trained to (arms of different lengths are compared at the same experience);
* ``success_auc``: the area under the greedy success curve, as the mean greedy success over the evaluations up to
  that common level step (1: solved from the first evaluation on).

Each measure is compared with a two-sided Mann-Whitney rank test (exact for small samples without ties, scipy's
``method="auto"``) and an effect size that needs no assumption on the values: the probability that a seed of the
arm does better than one of the baseline (ties count half), with a 95% percentile bootstrap interval (seeds
resampled within each arm, :data:`BOOTSTRAP` times, from a fixed seed, so the table is the same on every call).
The seeds are few: the intervals are wide, and a p-value is one number among several comparisons, not a verdict.
"""

from __future__ import annotations

import numpy as np

from multinav.metrics import LEARNED, first_step, succeeded

#: Bootstrap resamples of the effect size's interval.
BOOTSTRAP = 10_000
#: The arm each figure's other arms are compared with (by experiment name): one for the whole figure, or per arm
#: (the factorial compares each shaped arm with the plain arm of the same timeouts).
BASELINES: dict[str, str | dict[str, str]] = {
    "fig6-as-reference": "as-reference-plain",
    "fig6-whole-potential": {
        "as-reference-shaped": "as-reference-plain", "as-reference-shaped-exact": "as-reference-plain",
        "whole-potential-shaped": "as-reference-plain",
        "as-reference-shaped-bootstrapped": "ablation-plain-reference-network",
        "whole-potential-exact-bootstrapped": "ablation-plain-reference-network",
        "whole-potential-shaped-bootstrapped": "ablation-plain-reference-network",
        "whole-potential-active-passive": "ablation-plain-reference-network"},
}
#: Measures: name, whether larger is better, what the table calls it.
MEASURES = [("final_success", True, "final greedy success"),
            ("first_95", False, "first level step with greedy success ≥ 95%"),
            ("first_95_total", False, "first total_step with greedy success ≥ 95%"),
            ("goal_episodes", True, "training episodes reaching the goal by the common level step"),
            ("success_auc", True, "area under the greedy success curve to the common level step")]


def acting_columns(arm) -> tuple[str, str]:
    """(evaluation.csv prefix, final.csv member) of the arm's acting member."""
    return ("active_", "active") if arm.pair else ("", "single")


def seed_measures(arm, common_step: int) -> dict[str, list[float]]:
    prefix, member = acting_columns(arm)
    measures: dict[str, list[float]] = {name: [] for name, _, _ in MEASURES}
    for run in arm.runs:
        measures["final_success"].append(
            next((r["success_rate"] for r in run.final if r["member"] == member), float("nan")))
        success = [row[f"{prefix}success_rate"] for row in run.evaluation]
        for name, column in (("first_95", "step"), ("first_95_total", "total_step")):
            first = first_step([row[column] for row in run.evaluation], succeeded(success))
            measures[name].append(float("inf") if first is None else float(first))
        measures["goal_episodes"].append(
            float(sum(int(e["success"]) for e in run.episodes if e["step"] <= common_step)))
        upto = [v for row, v in zip(run.evaluation, success) if row["step"] <= common_step]
        measures["success_auc"].append(float(np.mean(upto)) if upto else float("nan"))
    return measures


def superiority(arm: np.ndarray, base: np.ndarray, larger_better: bool) -> float:
    """P(a seed of ``arm`` does better than one of ``base``), ties (two "never"s included) counting half."""
    a, b = (arm, base) if larger_better else (-arm, -base)
    with np.errstate(invalid="ignore"):
        diff = a[:, None] - b[None, :]
    tie = (diff == 0) | (np.isinf(a)[:, None] & np.isinf(b)[None, :] & (np.sign(a)[:, None] == np.sign(b)[None, :]))
    return float(((diff > 0) + 0.5 * tie).mean())


def bootstrap_interval(arm: np.ndarray, base: np.ndarray, larger_better: bool, seed: int = 0) -> tuple[float, float]:
    """95% percentile interval of :func:`superiority` over seeds resampled within each arm."""
    rng = np.random.default_rng(seed)
    a = arm[rng.integers(0, len(arm), (BOOTSTRAP, len(arm)))]
    b = base[rng.integers(0, len(base), (BOOTSTRAP, len(base)))]
    if not larger_better:
        a, b = -a, -b
    with np.errstate(invalid="ignore"):  # never − never (+∞ − +∞) is a tie, not NaN
        diff = a[:, :, None] - b[:, None, :]
        both = np.isinf(a)[:, :, None] & np.isinf(b)[:, None, :] & (np.sign(a)[:, :, None] == np.sign(b)[:, None, :])
    draws = ((diff > 0) + 0.5 * ((diff == 0) | both)).mean(axis=(1, 2))
    low, high = np.percentile(draws, [2.5, 97.5])
    return float(low), float(high)


def rank_test(arm: np.ndarray, base: np.ndarray) -> float:
    """Two-sided Mann-Whitney p-value (1 when the two samples are all one value)."""
    from scipy.stats import mannwhitneyu

    finite = np.concatenate([arm, base])
    if np.all(finite == finite[0]):
        return 1.0
    # +∞ ("never") ranks above every step; the test only uses ranks, so any value above all steps is the same.
    top = np.max(finite[np.isfinite(finite)], initial=0.0) + 1.0
    return float(mannwhitneyu(np.where(np.isfinite(arm), arm, top), np.where(np.isfinite(base), base, top),
                              alternative="two-sided", method="auto").pvalue)


def baselines_of(figure: str, arms: list) -> dict[str, str]:
    """Each arm's baseline (by experiment name) among ``arms``, the baselines themselves left out."""
    spec = BASELINES[figure]
    names = [arm.name for arm in arms]
    if isinstance(spec, str):
        return {name: spec for name in names if name != spec}
    return {name: spec[name] for name in names if name in spec}


def comparison_rows(arms: list, baselines: dict[str, str]) -> list[dict]:
    """One row per (arm, measure) for each arm of ``baselines`` (arm name → its baseline's name) present with its
    baseline; the baseline's own values in every row. Each arm is measured with its baseline at the level step every
    run of the two has trained to."""
    by_name = {arm.name: arm for arm in arms}
    rows = []
    for arm in arms:
        base_arm = by_name.get(baselines.get(arm.name))
        if base_arm is None or base_arm is arm:
            continue
        common = min(int(run.episodes[-1]["step"]) if run.episodes else 0 for a in (arm, base_arm) for run in a.runs)
        base, measures = seed_measures(base_arm, common), seed_measures(arm, common)
        for name, larger_better, label in MEASURES:
            a, b = np.array(measures[name]), np.array(base[name])
            low, high = bootstrap_interval(a, b, larger_better)
            rows.append({
                "experiment": arm.name, "baseline": base_arm.name, "measure": name, "common_step": common,
                "seeds": len(a), "baseline_seeds": len(b),
                "learned": sum(f >= LEARNED for f in measures["final_success"]),
                "baseline_learned": sum(f >= LEARNED for f in base["final_success"]),
                "per_seed": " ".join(_show(v) for v in a), "baseline_per_seed": " ".join(_show(v) for v in b),
                "p_better": superiority(a, b, larger_better), "p_better_low": low, "p_better_high": high,
                "rank_test_p": rank_test(a, b)})
    return rows


def _show(value: float) -> str:
    if np.isinf(value):
        return "never"
    return f"{value:.2f}" if value != int(value) or 0 < value < 1 else str(int(value))


def comparison_markdown(rows: list[dict]) -> str:
    labels = {name: label for name, _, label in MEASURES}
    lines = ["| experiment | baseline | measure | seeds learned (final success ≥ "
             f"{LEARNED:.0%}) | per seed | baseline per seed | P(a seed of the arm does better) "
             "[95% bootstrap CI] | rank test p (two-sided) |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['experiment']} | {r['baseline']} | {labels[r['measure']]} | {r['learned']}/{r['seeds']} "
                     f"against {r['baseline_learned']}/{r['baseline_seeds']} | {r['per_seed']} | "
                     f"{r['baseline_per_seed']} | {r['p_better']:.2f} [{r['p_better_low']:.2f}, "
                     f"{r['p_better_high']:.2f}] | {r['rank_test_p']:.3f} |")
    common = sorted({r["common_step"] for r in rows})
    lines += ["", "Acting member of every arm (the shaped learner that chooses the actions; plain DQN's one "
              "network). Level steps, not shifted by upper levels, except the total_step row. Common level step: "
              f"{', '.join(map(str, common))}. 0.5 = no difference; a seed that never reached 95% ranks last."]
    return "\n".join(lines) + "\n"
