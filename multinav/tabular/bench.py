"""``python -m multinav bench tabular``: env steps/s of the compiled shaped active/passive Q-learning on the 8-rooms
grid, against the loop a user would write first (gymnasium env + shaping wrapper + dict Q-tables), same map, same
work per step (ε-greedy action, one shaped and one true Q update), measured in the same process and run; then the
cost of whole runs from the shell (:func:`bench_runs`): the start of a command, and what each further run costs
against its kernels and exact evaluations alone.
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

import multinav
from multinav.config import EnvConfig, TaskConfig
from multinav.envs.factory import make_env
from multinav.experiment import ExperimentConfig, load_experiment
from multinav.shaping import ShapedReward, tabulate_potential
from multinav.tabular.common import evaluated_training, tabular_learner
from multinav.tabular.q_learning import QLearning, QLearningConfig
from multinav.tabular.value_iteration import value_iteration
from multinav.mappings import make_mapping, make_potential

GAMMA = 0.98


def _rooms8_grid():
    return make_env(EnvConfig(kind="grid_rooms", map="rooms8", start=[2, 3], fail_p=0.04, time_limit=70),
                    TaskConfig(kind="reach", goal="G"))


def gymnasium_dict_loop(env, potential, steps: int, seed: int) -> float:
    """The baseline: Algorithm 1 written directly against the gymnasium API. Returns env steps/s."""
    shaped = ShapedReward(env, potential, GAMMA)
    rng = np.random.default_rng(seed)
    q_active: dict = defaultdict(lambda: np.zeros(6))
    q_passive: dict = defaultdict(lambda: np.zeros(6))
    obs, _ = shaped.reset(seed=seed)
    start = time.perf_counter()
    for t in range(steps):
        s = tuple(obs)
        lr, eps = 0.05 + (0.01 - 0.05) * t / steps, max(0.1, 1.0 - t / steps)
        a = int(rng.integers(6)) if rng.random() < eps else int(np.argmax(q_active[s]))
        obs, r, terminated, truncated, info = shaped.step(a)
        s2 = tuple(obs)
        bootstrap = 0.0 if terminated else GAMMA
        q_active[s][a] += lr * (info["shaped_reward"] + bootstrap * q_active[s2].max() - q_active[s][a])
        q_passive[s][a] += lr * (r + bootstrap * q_passive[s2].max() - q_passive[s][a])
        if terminated or truncated:
            obs, _ = shaped.reset()
    return steps / (time.perf_counter() - start)


def compiled_loop(env, potential_table: np.ndarray, steps: int, seed: int) -> float:
    """Ours: the numba kernel on the env's exact model. Returns env steps/s (compilation excluded)."""
    cfg = QLearningConfig(total_steps=steps, gamma=GAMMA, learning_rate=0.05, learning_rate_end=0.01,
                          epsilon=1.0, epsilon_end=0.1)
    warm = QLearning(cfg, env.model, potential_table, GAMMA, False, np.random.default_rng(seed))
    warm.train(10)  # compile (or load the cache) outside the timing
    learner = QLearning(cfg, env.model, potential_table, GAMMA, False, np.random.default_rng(seed))
    start = time.perf_counter()
    learner.train(steps)
    return steps / (time.perf_counter() - start)


def kernel_run(exp: ExperimentConfig, seed: int) -> tuple[float, dict[str, list[dict]]]:
    """One run of a Q-learning hierarchy, its kernels and exact evaluations alone: each level's
    :func:`~multinav.tabular.common.evaluated_training`, with the learner, potential and step offset the hierarchy
    gives it, timed in CPU seconds. What else a run does (its envs, record, logs, tables, reports) is not timed.
    Returns the seconds and each level's evaluation rows (those of the run's evaluation.csv)."""

    seconds, rows, trained = 0.0, {}, {}
    for level, level_seed in zip(exp.levels, np.random.SeedSequence(seed).spawn(len(exp.levels))):
        if level.algorithm.kind != "q_learning":
            raise ValueError(f"kernel_run times Q-learning levels, not {level.algorithm.kind}")
        env = make_env(level.env, level.task, f"levels.{level.name}")
        potential, offset = None, 0
        if level.shaping is not None:
            upper_kind, upper_env, upper_value, offset = trained[level.shaping.source]
            mapping = make_mapping(level.env.kind, env, upper_kind, upper_env, f"levels.{level.name}.shaping")
            potential = make_potential(mapping, upper_env, upper_value)
        learn_seed, eval_seed = level_seed.spawn(2)
        learner = tabular_learner(QLearning, level, env, potential, np.random.default_rng(learn_seed))
        start = time.process_time()
        rows[level.name] = list(evaluated_training(learner, env.model, level, np.random.default_rng(eval_seed),
                                                   offset))
        seconds += time.process_time() - start
        trained[level.name] = (level.env.kind, env, learner.output_q().max(axis=1),
                               offset + level.algorithm.total_steps)
    return seconds, rows


def _shell(cwd: Path, *arguments: str) -> tuple[float, float]:
    """``python -m multinav train --out out <arguments>`` in ``cwd``, on this copy of the package: wall and CPU
    seconds (the command's and its workers')."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(Path(multinav.__file__).resolve().parent.parent), *filter(None, [os.environ.get("PYTHONPATH")])])}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "multinav", "train", "--out", "out", *arguments], cwd=cwd, env=env,
                   check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def bench_runs(extra: int = 20) -> dict:
    """The bundled default (Fig. 2b's shaped 8-rooms run) trained from the shell, each command into an empty
    directory: one run, the same with its budgets cut to 1000 + 2000 steps, and 1 + ``extra`` runs. An extra run's
    CPU (the difference of the last and the first, per run) is compared with its kernels and exact evaluations alone
    (:func:`kernel_run` in this process, the same seeds)."""
    exp = load_experiment(None)
    kernel_run(exp, 0)  # the kernels compiled (or loaded from numba's cache) before anything is timed
    with tempfile.TemporaryDirectory(prefix="multinav-bench-") as tmp:
        folders = [Path(tmp) / name for name in ("one", "tiny", "many")]
        for folder in folders:
            folder.mkdir()
        one = _shell(folders[0])
        tiny = _shell(folders[1], "--set", "levels.abstract.algorithm.total_steps=1000",
                      "--set", "levels.grid.algorithm.total_steps=2000")
        many = _shell(folders[2], "--runs", str(1 + extra))
    kernels = sum(kernel_run(exp, seed)[0] for seed in range(1, 1 + extra)) / extra
    per_run_cpu, per_run_wall = (many[1] - one[1]) / extra, (many[0] - one[0]) / extra
    print(f"`train` of the bundled default ({exp.name}) from the shell, numba's cache warm:")
    for what, (wall, cpu) in (("one run", one), ("budgets cut to 1000 + 2000 steps", tiny),
                              (f"{1 + extra} runs", many)):
        print(f"  {what + ':':<34} {wall:6.2f} s wall {cpu:6.2f} s CPU")
    print(f"  an extra run: {per_run_cpu:.3f} s CPU ({per_run_wall:.3f} s wall); its kernels and exact "
          f"evaluations alone: {kernels:.3f} s CPU; ratio {per_run_cpu / kernels:.2f}x")
    return {"one_run_s": one[0], "tiny_run_s": tiny[0], "runs_s": many[0], "extra_run_cpu_s": per_run_cpu,
            "extra_run_wall_s": per_run_wall, "kernels_cpu_s": kernels, "extra_run_ratio": per_run_cpu / kernels}


def bench_tabular(steps: int | None = None, seed: int = 0) -> dict:
    env = _rooms8_grid()
    # A meaningful potential: the exact abstract-like value of the grid itself is as good as any for timing.
    v_star, _ = value_iteration(env.model, GAMMA)
    potential = lambda obs: float(v_star[env.state_id(obs)])
    table = tabulate_potential(potential, env)
    baseline_steps = steps or 100_000
    ours_steps = (steps or 100_000) * 30
    baseline = gymnasium_dict_loop(_rooms8_grid(), potential, baseline_steps, seed)
    ours = compiled_loop(env, table, ours_steps, seed)
    result = {"baseline_steps_per_s": baseline, "ours_steps_per_s": ours, "ratio": ours / baseline}
    print(f"8-rooms grid, shaped active/passive Q-learning, {ours_steps} steps (ours) / {baseline_steps} (baseline)")
    print(f"  gymnasium loop + shaping wrapper + dict Q-tables: {baseline:12,.0f} env steps/s")
    print(f"  multinav compiled kernel on the exact model:      {ours:12,.0f} env steps/s")
    print(f"  ratio: {ours / baseline:.1f}x")
    return {**result, **bench_runs()}
