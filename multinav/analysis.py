"""``python -m multinav analyze potential|episodes|support RUN_DIR...``: measurements on runs.

``episodes``: how a deep level's exploration went over its training, from its ``episodes.csv`` (written at every
checkpoint, so a run still training counts up to its last one): per window of ``--window`` level steps, the
training episodes that reached the goal and those that entered the automaton's failure sink, out of the episodes
that ended in it. A total over the whole run hides what it shows: e.g. goal episodes that rise while ε is large and
stop as it decays.

``potential``: how close the potential handed down to a level was to the exact optimal value it estimates.

For a finished run whose bottom level is shaped by an upper tabular level, the potential is that level's V̂* as the
run used it (the passive learner's max-Q, or the exact V* with ``shaping.value: exact``, with the upper level's V̂*
where the learner never went under ``shaping.fill_unvisited``); for a run whose bottom level is tabular, the
potential it would hand down (its own V̂*). Against the exact V* of the level's known model (value iteration, the
level's γ):

* at the start (the bottom level's start cell in the automaton's initial state);
* along the optimal route: the states the exact-optimal policy visits from the start, weighted by their expected
  visits within the time limit: the share of that weight where V̂* is exactly 0 (the learner never valued the
  state: crossing into it costs the lower agent a shaping penalty −Φ(s)) and the weighted mean of V̂*/V*;
* over the reachable states with V* > 0, overall and per automaton state (:mod:`multinav.potential_quality`): the
  error of the shaping term F = γE[Φ(s′)] − Φ(s) each state and action gets (γ: the one the run shaped with; the
  level's own for a tabular bottom level), the value error, the share within 10% of V*, Spearman's rank
  correlation, and the share where V̂* is 0 (the "cliffs" of a learned potential; the exact V* has none).

``support``: whether each member's greedy policy stays where its replay buffer has data. At a deep run's newest
checkpoint (or the one of ``--step``), each member (active and passive with shaping, the single one without) plays
the greedy episodes of the evaluation at that step (``--episodes`` of them, the logged ones first, as ``test``); for
every state it visits, the replay rows of the same automaton state within ``SUPPORT_RADIUS`` cells (x, y) are counted. The passive learner of
Algorithm 1 learns off-policy from the active one's transitions, so nothing corrects its values of actions the
active learner rarely takes: a greedy route that leaves the data's support (few rows near it) is that extrapolation
error at work; the active learner's own route is covered by construction.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from multinav.config import check
from multinav.envs.factory import make_env
from multinav.evaluation import read_csv
from multinav.hierarchy import filled_upper, load_finished_level
from multinav.levels import first_logged_step, is_deep
from multinav.potential_quality import potential_quality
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


def potential_strength(run_dir: str | Path, gamma: float | None = None, fill_unvisited: str | None = None) -> dict:
    """The comparison above for one run (see the module docstring). For a run whose bottom level is tabular,
    ``gamma`` (the γ of F; default the level's own) and ``fill_unvisited`` (a level of the run) measure it as a
    level below would be shaped with ``shaping.gamma`` and ``shaping.fill_unvisited``."""

    run_dir = Path(run_dir)
    check((run_dir / "run.yaml").is_file(), str(run_dir), "not a run directory (no run.yaml)")
    exp = load_run(run_dir / "run.yaml")
    bottom = exp.levels[-1]
    names = [level.name for level in exp.levels]
    # A deep bottom level: the potential it was shaped with; a tabular one: its own V̂*, as it would hand it down.
    shaped = is_deep(bottom) and bottom.shaping is not None and bottom.shaping.source in names
    check(shaped or not is_deep(bottom), str(run_dir),
          "its bottom level is neither tabular nor shaped by an upper level of the same run")
    for flag, value in (("--gamma", gamma), ("--fill-unvisited", fill_unvisited)):
        check(value is None or not shaped, flag, f"{run_dir}: its deep level is shaped as its shaping section "
              "says; the flag is for a run whose bottom level is tabular")
    check(gamma is None or 0.0 < gamma <= 1.0, "--gamma", f"must be in (0, 1], got {gamma}")
    check(fill_unvisited is None or fill_unvisited in names[:-1], "--fill-unvisited",
          f"{run_dir} has no upper level {fill_unvisited!r} (levels: {', '.join(names)})")
    source_cfg = exp.levels[names.index(bottom.shaping.source)] if shaped else bottom
    source = load_finished_level(run_dir, source_cfg)
    check(source is not None and source.value is not None, str(run_dir),
          f"level {source_cfg.name!r} has not finished")
    model = source.env.model
    v_star, q_star = value_iteration(model, source_cfg.algorithm.gamma)
    if shaped and bottom.shaping.value == "exact":
        source = replace(source, value=v_star)
    fill_unvisited = bottom.shaping.fill_unvisited if shaped else fill_unvisited
    if fill_unvisited is not None:
        fill_cfg = exp.levels[names.index(fill_unvisited)]
        fill = load_finished_level(run_dir, fill_cfg)
        check(fill is not None, str(run_dir), f"level {fill_cfg.name!r} has not finished")
        source = filled_upper(source, fill, f"levels.{bottom.name}.shaping" if shaped else "--fill-unvisited")
    if shaped:
        gamma = bottom.algorithm.gamma if bottom.shaping.gamma is None else bottom.shaping.gamma
        lower_env = make_env(bottom.env, bottom.task, f"levels.{bottom.name}")
        mapping = make_mapping(bottom.env.kind, lower_env, source.kind, source.env, f"levels.{bottom.name}.shaping")
        start = source.env.state_id(mapping(lower_env.reset(seed=0)[0]))
    else:
        gamma = source_cfg.algorithm.gamma if gamma is None else gamma
        start = int(np.argmax(model.start))
    v_hat = source.value
    visits = optimal_occupancy(model, greedy_policy(q_star))
    on_route = (visits > 0) & (v_star > 0)
    weight = visits[on_route] / visits[on_route].sum()
    dfa = source.env.task.dfa
    quality = potential_quality(model, v_hat, v_star, gamma, dfa.n_states, dfa.state_names)
    return {"run": str(run_dir), "level": source_cfg.name, "start_state": int(start),
            "v_hat_start": float(v_hat[start]), "v_star_start": float(v_star[start]),
            "route_zero_share": float(weight[v_hat[on_route] == 0].sum()),
            "route_ratio": float((weight * v_hat[on_route] / v_star[on_route]).sum()), **quality}


#: The columns of the overall table: (heading, key, format).
_OVERALL = (("V̂*(start)", "v_hat_start", "{:.3f}"), ("V*(start)", "v_star_start", "{:.3f}"),
            ("optimal route: share with V̂* = 0", "route_zero_share", "{:.0%}"),
            ("optimal route: mean V̂*/V*", "route_ratio", "{:.2f}"),
            ("shaping-term error", "shaping_term_error", "{:.3f}"), ("value error", "value_error", "{:.3f}"),
            ("within 10% of V*", "within_10pc", "{:.0%}"), ("Spearman", "spearman", "{:.3f}"),
            ("V̂* = 0", "zero_share", "{:.0%}"))


def potential_report(runs: list[str], gamma: float | None = None, fill_unvisited: str | None = None) -> str:
    """Two markdown tables of :func:`potential_strength` for several runs, and the mean over them: the measures
    overall, then the shaping-term error and the share of V̂* = 0 per automaton state."""
    results = [potential_strength(run, gamma, fill_unvisited) for run in runs]
    for r in results:
        r.update(r.pop("overall"))
    names = list(dict.fromkeys(q for r in results for q in r["by_automaton_state"]))
    label = lambda r: "/".join(Path(r["run"]).parts[-2:])  # noqa: E731  (<experiment>/seed<S>)
    rows = [(label(r), [r]) for r in results] + ([(f"mean of {len(results)}", results)] if len(results) > 1 else [])

    def mean(group, get) -> float:  # over the runs where the measure is defined (Spearman of a constant Φ is not)
        values = np.array([get(r) for r in group], dtype=float)
        return float(values[~np.isnan(values)].mean()) if (~np.isnan(values)).any() else float("nan")

    head = "| run | " + " | ".join(h for h, _, _ in _OVERALL) + " |"
    lines = [f"Potential from level {results[0]['level']!r}, over its reachable states with V* > 0:", "",
             head, "|" + "---|" * (head.count("|") - 1)]
    for name, group in rows:
        lines.append(f"| {name} | " + " | ".join(fmt.format(mean(group, lambda r, k=key: r[k]))
                                                 for _, key, fmt in _OVERALL) + " |")
    head = "| run | " + " | ".join(f"{q}: shaping-term error / V̂* = 0" for q in names) + " |"
    lines += ["", "Per automaton state (reachable states with V* > 0):", "", head, "|" + "---|" * (head.count("|") - 1)]
    nan = {"shaping_term_error": np.nan, "zero_share": np.nan}
    for name, group in rows:
        cells = []
        for q in names:
            err = mean(group, lambda r: r["by_automaton_state"].get(q, nan)["shaping_term_error"])
            zero = mean(group, lambda r: r["by_automaton_state"].get(q, nan)["zero_share"])
            cells.append(f"{err:.3f} / {zero:.0%}")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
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
        level = load_run(run_dir / "run.yaml").levels[-1]
        check(is_deep(level), str(run_dir), f"its bottom level {level.name!r} is tabular, whose episode log "
              "records lengths and returns, not goal or sink episodes: analyze episodes reads a deep level's")
        path = run_dir / "logs" / level.name / "episodes.csv"
        finished = (run_dir / "finished.json").is_file()
        check(path.is_file() or not finished, str(run_dir), f"damaged: finished, but without "
              f"{path.relative_to(run_dir)}; delete the run's directory to retrain it")
        check(path.is_file(), str(run_dir), f"not logged yet: level {level.name!r} writes its episode log with "
              f"its first checkpoint, at level step {first_logged_step(level)}")
        rows = read_csv(path, ("step", "success", "sink"))
        last = int(rows[-1]["step"]) if rows else 0
        per_run.append((run_dir, episode_windows(rows, window), last if finished else f"{last} (not finished)"))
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
                    step: int | None = None, gamma: float | None = None, fill_unvisited: str | None = None) -> int:
    check(what in ("potential", "episodes", "support"), "analyze",
          f"unknown analysis {what!r} (known: potential, episodes, support)")
    check(bool(runs), f"analyze {what}", "give at least one run directory")
    check(window > 0, "--window", f"must be > 0, got {window}")
    check(episodes > 0, "--episodes", f"must be > 0, got {episodes}")
    for run in runs:
        check(Path(run).is_dir(), run, "no such run directory")
    for flag, value in (("--gamma", gamma), ("--fill-unvisited", fill_unvisited)):
        check(value is None or what == "potential", flag, "is for analyze potential")
    reports = {"potential": lambda: potential_report(runs, gamma, fill_unvisited), "episodes": lambda: episodes_report(runs, window),
               "support": lambda: support_report(runs, episodes, step)}
    print(reports[what](), end="")
    return 0

