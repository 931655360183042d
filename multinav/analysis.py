"""``python -m multinav analyze potential|episodes|support RUN_DIR...``: measurements on runs.

``episodes``: how a deep level's exploration went over its training, from its ``episodes.csv`` (written at every
checkpoint, so a run still training counts up to its last one): per window of ``--window`` level steps, the
training episodes that reached the goal and those that entered the automaton's failure sink, out of the episodes
that ended in it. A total over the whole run hides what it shows: e.g. goal episodes that rise while ε is large and
stop as it decays.

``potential``: how informative the potential handed down to a level was.

For a finished run whose bottom level is shaped by an upper tabular level, compare the learned V̂* of that upper
level (the passive learner's max-Q, what Φ = V̂*∘φ used) with the exact V* of its known model (value iteration,
the upper level's γ):

* at the bottom level's start (its start cell in the automaton's initial state);
* along the optimal route: the upper states the exact-optimal policy visits from the start, weighted by their
  expected visits within the time limit: the share of that weight where V̂* is exactly 0 (the learner never
  valued the state: crossing into it costs the lower agent a shaping penalty −Φ(s)) and the weighted mean of V̂*/V*;
* per automaton state: the share of upper states with V* > 0 where V̂* is 0 (the "cliffs" of a learned potential;
  the exact V* has none).

``support``: whether each member's greedy policy stays where its replay buffer has data. At a deep run's newest
checkpoint (or the one of ``--step``), each member (active and passive with shaping, the single one without) plays
the greedy episodes of the evaluation at that step (``--episodes`` of them, the logged ones first, as ``test``); for
every state it visits, the replay rows of the same automaton state within ``SUPPORT_RADIUS`` cells (x, y) are counted. The passive learner of
Algorithm 1 learns off-policy from the active one's transitions, so nothing corrects its values of actions the
active learner rarely takes: a greedy route that leaves the data's support (few rows near it) is that extrapolation
error at work; the active learner's own route is covered by construction.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from multinav.config import check
from multinav.envs.factory import make_env
from multinav.evaluation import read_csv
from multinav.hierarchy import load_finished_level
from multinav.run_record import load_run
from multinav.mappings import make_mapping
from multinav.metrics import run_episodes
from multinav.rllib.checkpoints import CHECKPOINT_PREFIX, latest_checkpoint, list_checkpoints
from multinav.rllib.seeds import evaluation_seeds, stored_eval_seed
from multinav.tabular.value_iteration import greedy_policy, value_iteration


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

    run_dir = Path(run_dir)
    check((run_dir / "run.yaml").is_file(), str(run_dir), "not a run directory (no run.yaml)")
    exp = load_run(run_dir / "run.yaml")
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


def episode_windows(episodes: list[dict], window: int) -> dict[int, tuple[int, int, int]]:
    """Per window k (level steps in (k·window, (k+1)·window], by the step an episode ended at): (episodes, goal
    episodes, sink episodes); windows without an episode are left out."""
    counts: dict[int, list[int]] = {}
    for e in episodes:
        k = (int(e["step"]) - 1) // window
        c = counts.setdefault(k, [0, 0, 0])
        c[0] += 1
        c[1] += int(e["success"])
        c[2] += int(e["sink"])
    return {k: tuple(v) for k, v in sorted(counts.items())}


def episodes_report(runs: list[str], window: int) -> str:
    """A markdown table of :func:`episode_windows` for the bottom level of each run: ``goal/episodes`` per window
    and the share of the window's episodes that entered the failure sink."""

    per_run = []
    for run in runs:
        run_dir = Path(run)
        check((run_dir / "run.yaml").is_file(), str(run_dir), "not a run directory (no run.yaml)")
        level = load_run(run_dir / "run.yaml").levels[-1].name
        path = run_dir / "logs" / level / "episodes.csv"
        check(path.is_file(), str(path), "no episode log: has the level started and reached a checkpoint?")
        rows = read_csv(path, ("step", "success", "sink"))
        per_run.append((run_dir, episode_windows(rows, window), int(rows[-1]["step"]) if rows else 0))
    keys = sorted({k for _, windows, _ in per_run for k in windows})
    steps = lambda n: f"{n // 1000}k" if n and n % 1000 == 0 else str(n)  # noqa: E731
    label = lambda k: f"{steps(k * window)}–{steps((k + 1) * window)}"  # noqa: E731
    head = "| run | to step | " + " | ".join(label(k) for k in keys) + " | all |"
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    cell = lambda n, goal, sink: f"{goal}/{n} ({100 * sink / n:.0f}% sink)" if n else "-"  # noqa: E731
    for run_dir, windows, last in per_run:
        cells = [cell(*windows.get(k, (0, 0, 0))) for k in keys]
        total = cell(*(sum(v[i] for v in windows.values()) for i in range(3)))
        lines.append(f"| {run_dir.parent.name}/{run_dir.name} | {last} | " + " | ".join(cells) + f" | {total} |")
    return "\n".join(lines) + "\n"


#: support: replay rows within this distance (cells, in x and y) of a visited state count as data near it.
SUPPORT_RADIUS = 0.5
#: support: a visited state with fewer replay rows near it than this is off the data's support.
SPARSE_ROWS = 10


def replay_support(route: np.ndarray, route_automaton: np.ndarray, states: np.ndarray,
                   automaton: np.ndarray) -> np.ndarray:
    """Per visited state (x, y first), the replay rows in the same automaton state within ``SUPPORT_RADIUS``."""
    return np.array([int(((automaton == q) & (np.hypot(states[:, 0] - x[0], states[:, 1] - x[1]) < SUPPORT_RADIUS))
                         .sum()) for x, q in zip(route, route_automaton)])


def support_of_run(run_dir: str | Path, episodes: int, step: int | None = None) -> list[dict]:
    """:func:`replay_support` of each member's greedy episodes at a deep run's checkpoint of ``step`` (None: the
    newest; see the module docstring)."""
    import json

    from multinav.rllib.policy import load_policy  # torch and Ray: only for a deep run

    run_dir = Path(run_dir)
    check((run_dir / "run.yaml").is_file(), str(run_dir), "not a run directory (no run.yaml)")
    level = load_run(run_dir / "run.yaml").levels[-1]
    check(level.env.kind == "continuous_rooms", str(run_dir), f"its bottom level is {level.env.kind}, not a deep level")
    models = run_dir / "models" / level.name
    check(models.is_dir(), str(models), "no checkpoints: has the level reached its first checkpoint?")
    if step is not None:
        kept = {int(p.name[len(CHECKPOINT_PREFIX):]): p for p in list_checkpoints(models)}
        check(step in kept, "--step", f"no checkpoint of step {step} in {models} (kept: "
              f"{', '.join(map(str, sorted(kept))) or 'none'})")
    ckpt = latest_checkpoint(models if step is None else kept[step])
    meta = json.loads((ckpt / "meta.json").read_text())
    with np.load(ckpt / "replay.npz") as replay:  # PrioritizedReplay.get_state: the filled rows only
        states, automaton = replay["data/state"], replay["data/automaton"]
    seeds = evaluation_seeds(stored_eval_seed(meta), int(meta["step"]), episodes)
    env = make_env(level.env, level.task, f"levels.{level.name}")
    members = ["active", "passive"] if meta["members"] == 2 else ["output"]
    results = []
    for member in members:
        policy = load_policy(ckpt, member)
        near, ended, successes = [], [], 0
        for seed in seeds:
            visited = []

            def recording(obs, visited=visited):
                visited.append((np.asarray(obs["state"]), int(obs["automaton"])))
                return policy(obs)

            (_, _, success), = run_episodes(env, recording, [seed], float(meta["algorithm"]["gamma"]))
            counts = replay_support(np.array([x for x, _ in visited]), np.array([q for _, q in visited]),
                                    states, automaton)
            near.append(counts)
            successes += success
            if not success:
                ended.append(counts[-1])
        near = np.concatenate(near)
        results.append({"run": f"{run_dir.parent.name}/{run_dir.name}", "step": int(meta["step"]),
                        "member": "single" if member == "output" else member,
                        "success": successes / len(seeds), "episodes": len(seeds),
                        "sparse_share": float((near < SPARSE_ROWS).mean()), "median_rows": float(np.median(near)),
                        "failed_end_rows": float(np.median(ended)) if ended else None})
    return results


def support_report(runs: list[str], episodes: int, step: int | None = None) -> str:
    """A markdown table of :func:`support_of_run` for several runs, one row per run and member."""
    head = (f"| run | step | member | greedy success | visited states with < {SPARSE_ROWS} replay rows near | "
            "replay rows near a visited state (median) | where failed episodes end: rows near (median) |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for run in runs:
        for r in support_of_run(run, episodes, step):
            end = "-" if r["failed_end_rows"] is None else f"{r['failed_end_rows']:.0f}"
            lines.append(f"| {r['run']} | {r['step']} | {r['member']} | {r['success']:.2f} ({r['episodes']} episode{'s' if r['episodes'] != 1 else ''}) "
                         f"| {100 * r['sparse_share']:.0f}% | {r['median_rows']:.0f} | {end} |")
    lines.append("")
    lines.append(f"Near: same automaton state, within {SUPPORT_RADIUS} cells in (x, y); of the replay's rows at the "
                 "checkpoint.")
    return "\n".join(lines) + "\n"


def analyze_command(what: str, runs: list[str], window: int = 100_000, episodes: int = 10,
                    step: int | None = None) -> int:
    check(what in ("potential", "episodes", "support"), "analyze",
          f"unknown analysis {what!r} (known: potential, episodes, support)")
    check(bool(runs), f"analyze {what}", "give at least one run directory")
    check(window > 0, "--window", f"must be > 0, got {window}")
    check(episodes > 0, "--episodes", f"must be > 0, got {episodes}")
    for run in runs:
        check(Path(run).is_dir(), run, "no such run directory")
    reports = {"potential": lambda: potential_report(runs), "episodes": lambda: episodes_report(runs, window),
               "support": lambda: support_report(runs, episodes, step)}
    print(reports[what](), end="")
    return 0

