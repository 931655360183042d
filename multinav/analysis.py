"""``python -m multinav analyze potential RUN_DIR...``: how informative the potential handed down to a level was.

For a finished run whose bottom level is shaped by an upper tabular level, compare the learned V̂* of that upper
level (the passive learner's max-Q, what Φ = V̂*∘φ used) with the exact V* of its known model (value iteration,
the upper level's γ):

* at the bottom level's start (its start cell in the automaton's initial state);
* along the optimal route: the upper states the exact-optimal policy visits from the start, weighted by their
  expected visits within the time limit: the share of that weight where V̂* is exactly 0 (the learner never
  valued the state: crossing into it costs the lower agent a shaping penalty −Φ(s)) and the weighted mean of V̂*/V*;
* per automaton state: the share of upper states with V* > 0 where V̂* is 0 (the "cliffs" of a learned potential;
  the exact V* has none).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from multinav.config import check


def optimal_occupancy(model, policy: np.ndarray) -> np.ndarray:
    """Expected visits of each state within the time limit under a deterministic policy, from the start
    distribution (terminal transitions end the episode)."""
    states = np.arange(model.n_states)
    prob = model.prob[states, policy]  # [S, K]
    nxt = model.next_state[states, policy]
    alive = prob * ~model.terminal[states, policy]
    mass, visits = model.start.copy(), np.zeros(model.n_states)
    for _ in range(model.time_limit):
        visits += mass
        step = np.zeros(model.n_states)
        np.add.at(step, nxt.ravel(), (mass[:, None] * alive).ravel())
        mass = step
    return visits


def potential_strength(run_dir: str | Path) -> dict:
    """The comparison above for one run (see the module docstring)."""
    from multinav.envs.registration import make_env
    from multinav.hierarchy import load_experiment, load_finished_level
    from multinav.mappings import make_mapping
    from multinav.tabular.value_iteration import greedy_policy, value_iteration

    run_dir = Path(run_dir)
    check((run_dir / "run.yaml").is_file(), str(run_dir), "not a run directory (no run.yaml)")
    exp = load_experiment(str(run_dir / "run.yaml"))
    bottom = exp.levels[-1]
    names = [level.name for level in exp.levels]
    check(bottom.shaping is not None and bottom.shaping.source in names, str(run_dir),
          "its bottom level is not shaped by an upper level of the same run")
    upper_cfg = exp.levels[names.index(bottom.shaping.source)]
    upper = load_finished_level(run_dir, upper_cfg)
    check(upper is not None and upper.value is not None, str(run_dir), f"level {upper_cfg.name!r} has not finished")
    model = upper.env.model
    v_star, q_star = value_iteration(model, upper_cfg.algorithm.gamma)
    v_hat = upper.value
    lower_env = make_env(bottom.env, bottom.task, f"levels.{bottom.name}")
    mapping = make_mapping(bottom.env.kind, lower_env, upper.kind, upper.env, f"levels.{bottom.name}.shaping")
    start_obs, _ = lower_env.reset(seed=0)
    start = upper.env.state_id(mapping(start_obs))
    visits = optimal_occupancy(model, greedy_policy(q_star))
    on_route = (visits > 0) & (v_star > 0)
    weight = visits[on_route] / visits[on_route].sum()
    n_q = upper.env.task.dfa.n_states
    automaton = np.arange(model.n_states) % n_q
    per_q = {}
    for q in range(n_q):
        valued = (automaton == q) & (v_star > 0)
        if valued.any():
            per_q[upper.env.task.dfa.state_names[q]] = float((v_hat[valued] == 0).mean())
    return {"run": str(run_dir), "upper_level": upper_cfg.name, "start_state": int(start),
            "v_hat_start": float(v_hat[start]), "v_star_start": float(v_star[start]),
            "route_zero_share": float(weight[v_hat[on_route] == 0].sum()),
            "route_ratio": float((weight * v_hat[on_route] / v_star[on_route]).sum()),
            "zero_share_by_automaton_state": per_q}


def potential_report(runs: list[str]) -> str:
    """A markdown table of :func:`potential_strength` for several runs, and the mean over them."""
    results = [potential_strength(run) for run in runs]
    names = list(results[0]["zero_share_by_automaton_state"])
    head = ("| run | V̂*(start) | V*(start) | optimal route: share with V̂* = 0 | optimal route: mean V̂*/V* | "
            + " | ".join(f"V̂* = 0 in {q}" for q in names) + " |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]

    def line(label: str, rows: list[dict]) -> str:
        mean = lambda key: float(np.mean([r[key] for r in rows]))  # noqa: E731
        per_q = [float(np.mean([r["zero_share_by_automaton_state"].get(q, np.nan) for r in rows])) for q in names]
        return (f"| {label} | {mean('v_hat_start'):.3f} | {mean('v_star_start'):.3f} | "
                f"{100 * mean('route_zero_share'):.0f}% | {mean('route_ratio'):.2f} | "
                + " | ".join(f"{100 * v:.0f}%" for v in per_q) + " |")

    for r in results:
        lines.append(line(Path(r["run"]).name if Path(r["run"]).name.startswith("seed") else r["run"], [r]))
    if len(results) > 1:
        lines.append(line(f"mean of {len(results)}", results))
    return "\n".join(lines) + "\n"


def analyze_command(what: str, runs: list[str]) -> int:
    check(what == "potential", "analyze", f"unknown analysis {what!r} (known: potential)")
    check(bool(runs), "analyze potential", "give at least one run directory")
    for run in runs:
        check(Path(run).is_dir(), run, "no such run directory")
    print(potential_report(runs), end="")
    return 0

