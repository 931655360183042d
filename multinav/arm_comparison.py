"""Each arm of a deep figure against the figure's baseline arm, seed by seed (``<figure>-comparison.md``/``.csv``).

Per seed of an arm, of its **acting** member (the network that chooses the actions: the one the paper plots, and
for an arm with one learner its output):

* ``learned``: the final greedy success (``final.csv``, the config's ``final_episodes``) is ≥ :data:`LEARNED`;
* ``first_95``: the first *level* step at which that seed's greedy success is ≥ 95% (never: +∞, ranked last);
* ``goal_episodes``: training episodes that reached the goal by the level step every run of the two arms has
  trained to (arms of different lengths are compared at the same experience).

Each measure is compared with a two-sided Mann-Whitney rank test (exact for small samples without ties, scipy's
``method="auto"``) and an effect size that needs no assumption on the values: the probability that a seed of the
arm does better than one of the baseline (ties count half), with a 95% percentile bootstrap interval (seeds
resampled within each arm, :data:`BOOTSTRAP` times, from a fixed seed, so the table is the same on every call).
The seeds are few: the intervals are wide, and a p-value is one number among several comparisons, not a verdict.
"""

from __future__ import annotations

import numpy as np

from multinav.metrics import first_step, succeeded

#: Final greedy success at or above which a seed counts as having learned the task.
LEARNED = 0.9
#: Bootstrap resamples of the effect size's interval.
BOOTSTRAP = 10_000
#: The arm each figure's other arms are compared with (by experiment name).
BASELINES = {"fig6-as-reference": "as-reference-plain"}
#: Measures: name, whether larger is better, what the table calls it.
MEASURES = [("final_success", True, "final greedy success"),
            ("first_95", False, "first level step with greedy success ≥ 95%"),
            ("goal_episodes", True, "training episodes reaching the goal by the common level step")]


def acting_columns(arm) -> tuple[str, str]:
    """(evaluation.csv prefix, final.csv member) of the arm's acting member."""
    return ("active_", "active") if arm.pair else ("", "single")


def seed_measures(arm, common_step: int) -> dict[str, list[float]]:
    prefix, member = acting_columns(arm)
    finals, firsts, goals = [], [], []
    for run in arm.runs:
        finals.append(next((r["success_rate"] for r in run.final if r["member"] == member), float("nan")))
        first = first_step([row["step"] for row in run.evaluation],
                           succeeded([row[f"{prefix}success_rate"] for row in run.evaluation]))
        firsts.append(float("inf") if first is None else float(first))
        goals.append(float(sum(int(e["success"]) for e in run.episodes if e["step"] <= common_step)))
    return {"final_success": finals, "first_95": firsts, "goal_episodes": goals}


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


def comparison_rows(arms: list, baseline: str) -> list[dict]:
    """One row per (arm other than the baseline, measure); the baseline's own values in every row."""
    base_arm = next((arm for arm in arms if arm.name == baseline), None)
    if base_arm is None:
        return []
    common = min(int(run.episodes[-1]["step"]) if run.episodes else 0 for arm in arms for run in arm.runs)
    base = seed_measures(base_arm, common)
    rows = []
    for arm in arms:
        if arm is base_arm:
            continue
        measures = seed_measures(arm, common)
        for name, larger_better, label in MEASURES:
            a, b = np.array(measures[name]), np.array(base[name])
            low, high = bootstrap_interval(a, b, larger_better)
            rows.append({
                "experiment": arm.name, "baseline": baseline, "measure": name, "common_step": common,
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
    lines = ["| experiment | measure | seeds learned (final success ≥ "
             f"{LEARNED:.0%}) | per seed | baseline ({rows[0]['baseline']}) per seed | P(a seed of the arm does better) "
             "[95% bootstrap CI] | rank test p (two-sided) |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['experiment']} | {labels[r['measure']]} | {r['learned']}/{r['seeds']} against "
                     f"{r['baseline_learned']}/{r['baseline_seeds']} | {r['per_seed']} | {r['baseline_per_seed']} "
                     f"| {r['p_better']:.2f} [{r['p_better_low']:.2f}, {r['p_better_high']:.2f}] "
                     f"| {r['rank_test_p']:.3f} |")
    lines += ["", f"Acting member of every arm (the shaped learner that chooses the actions; plain DQN's one "
              f"network). Level steps, not shifted by upper levels. Common level step: {rows[0]['common_step']}. "
              "0.5 = no difference; a seed that never reached 95% ranks last."]
    return "\n".join(lines) + "\n"
