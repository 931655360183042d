"""How close a handed-down potential is to the exact optimal value of the level it comes from.

Shaping does not use Φ itself but its differences: each state and action of the level gets
F(s, a) = γ E[Φ(s′) | s, a] − Φ(s). A Φ within a few percent of V* in value can still give the wrong F where its
errors vary from state to state (a learner that valued only its own route is flat elsewhere), so the measures are:

* ``shaping_term_error``: mean |F̂ − F*| / mean |F*| over every state and action, with F* the term of the exact V*;
* ``value_error``: mean |Φ − V*| / V*;
* ``within_10pc``: the share of states with |Φ − V*| ≤ 0.1 V*;
* ``spearman``: Spearman's rank correlation of Φ and V* (ranks of ties averaged);
* ``zero_share``: the share of states where Φ is 0 (never valued).

All over the states that matter: reachable from the level's start (:attr:`TabularModel.reachable`) with V* > 0 (the
task can still be completed from them), overall and per automaton state. E[Φ(s′)] is over the model's outcomes,
terminal ones included: the potential is not zeroed at episode end (the paper's shaping).
"""

from __future__ import annotations

import numpy as np

from multinav.envs.model import TabularModel

MEASURES = ("shaping_term_error", "value_error", "within_10pc", "spearman", "zero_share")


def shaping_terms(model: TabularModel, phi: np.ndarray, gamma: float) -> np.ndarray:
    """F(s, a) = γ E[Φ(s′)] − Φ(s), [S, A]."""
    return gamma * (model.prob * phi[model.next_state]).sum(axis=2) - phi[:, None]


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman's rank correlation (NaN when either side is constant)."""
    from scipy.stats import spearmanr  # scipy only for the analysis, not for training

    if np.ptp(a) == 0 or np.ptp(b) == 0:
        return float("nan")
    return float(spearmanr(a, b).statistic)


def _measures(phi, v_star, f_hat, f_star, states: np.ndarray) -> dict[str, float]:
    p, v = phi[states], v_star[states]
    err = np.abs(p - v)
    return {"states": int(states.sum()),
            "shaping_term_error": float(np.abs(f_hat[states] - f_star[states]).mean() / np.abs(f_star[states]).mean()),
            "value_error": float((err / v).mean()), "within_10pc": float((err <= 0.1 * v).mean()),
            "spearman": spearman(p, v), "zero_share": float((p == 0).mean())}


def potential_quality(model: TabularModel, phi: np.ndarray, v_star: np.ndarray, gamma: float,
                      n_automaton: int, names: tuple[str, ...]) -> dict:
    """The measures above for Φ (by state id of ``model``, a product model with ids inner·|Q| + q) against V*:
    ``{"overall": {...}, "by_automaton_state": {name: {...}}}``; automaton states with no state that matters are
    left out."""
    f_hat, f_star = shaping_terms(model, phi, gamma), shaping_terms(model, v_star, gamma)
    matters = model.reachable & (v_star > 0)
    automaton = np.arange(model.n_states) % n_automaton
    by_q = {names[q]: _measures(phi, v_star, f_hat, f_star, matters & (automaton == q))
            for q in range(n_automaton) if (matters & (automaton == q)).any()}
    return {"overall": _measures(phi, v_star, f_hat, f_star, matters), "by_automaton_state": by_q}
