"""Fig. 6 as the reference ran it (experiments/fig6-as-reference): one shaped learner (``passive: false``) is
Algorithm 1's active member alone, trained on the shaped reward with its own priorities and evaluated as the output;
a continuous level shaped from the abstract level has Φ = V̂*_abstract(room of the rounded cell, q); and
``reproduce fig6-as-reference`` on a tiny profile writes the figure, the table and the comparison with the baseline."""

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from multinav.arm_comparison import _show
from multinav.deep_plots import read_final
from multinav.evaluation import read_csv
from multinav.experiment import load_experiment
from multinav.rllib import level as deep
from test_dqn import context, corridor_level
from test_fig6 import CONTINUOUS, CORRIDOR, GRID, reproduce_here

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("network", ["paper", "reference"])
def test_one_shaped_learner_is_the_active_member_of_algorithm_1_alone(tmp_path, network):
    """``passive: false`` with shaping: one member, on the shaped reward, whose own TD errors set the priorities. Given
    the pair's initial weights and ``priority_from: active``, it makes the pair's active member's updates, bit for bit
    on the C++ kernels (the pair's active member is trained on r + F: test_dqn), and it is the level's output."""
    kw = dict(learning_starts=100, updates_per_step=1, network=network)
    single = deep.DeepLevelTrainer(context(corridor_level(400, shaped=True, passive=False, **kw), tmp_path / "one"))
    pair = deep.DeepLevelTrainer(context(corridor_level(400, shaped=True, priority_from="active", **kw),
                                         tmp_path / "pair"))
    assert single.members == 1 and single.reward_columns == ["shaped_rewards"]
    with torch.no_grad():
        for nets in ((single.module.qnet, pair.module.qnet), (single.module.target_qnet, pair.module.target_qnet)):
            for alone, two in zip(*(net.parameters() for net in nets)):
                two[0] = alone[0]
    initial = [param[0].detach().clone() for param in single.module.qnet.parameters()]
    steps = 300 if network == "paper" else 104  # the torch path rounds a module of 2 members differently
    single.train_until(steps)
    pair.train_until(steps)
    assert single.learner.num_sgd_steps == pair.learner.num_sgd_steps == [steps - 96]
    exact = network == "paper"
    for before, alone, two in zip(initial, single.module.qnet.parameters(), pair.module.qnet.parameters()):
        assert not torch.equal(alone[0], before)
        torch.testing.assert_close(two[0], alone[0], rtol=0, atol=0 if exact else 1e-5)
    run, = single.runs
    shaped, true = run.replay.data["shaped_reward"][:run.replay.size], run.replay.data["reward"][:run.replay.size]
    assert not np.array_equal(shaped, true)  # the two rewards differ, so which one it learns from matters
    if exact:
        np.testing.assert_array_equal(single.runs[0].replay.sum_tree, pair.runs[0].replay.sum_tree)
    # The output is that one member: the logged output columns are its greedy episodes, the "active" ones the same.
    row = single.evaluate(run)
    assert [row[f"active_{k}"] for k in ("length_mean", "success_rate", "return_mean")] == \
        [row[k] for k in ("length_mean", "success_rate", "return_mean")]
    obs, _ = run.eval_env.reset(seed=1)
    assert single.output_action(run, obs) == single.acting_action(run, obs)


def test_a_continuous_level_shaped_from_the_abstract_level():
    """Φ(x, y, θ, v, q) = V̂*_abstract(room of the cell (rint x, rint y), q) on the office map of arm R2, with a value
    table whose entries are all different, on states placed by hand (the rooms read off the map by eye)."""
    from multinav.envs.factory import make_env
    from multinav.mappings import make_mapping, make_potential

    exp = load_experiment(str(ROOT / "experiments/fig6-as-reference/r2-shaped-abstract.yaml"))
    abstract, continuous = exp.levels
    assert continuous.shaping.source == "abstract" and [lv.name for lv in exp.levels] == ["abstract", "continuous"]
    upper = make_env(abstract.env, abstract.task, "levels.abstract")
    lower = make_env(continuous.env, continuous.task, "levels.continuous")
    n_q = upper.task.dfa.n_states
    value = np.arange(upper.model.n_states, dtype=float) * 0.01 + 0.5
    potential = make_potential(make_mapping("continuous_rooms", lower, "abstract_rooms", upper, "shaping"),
                               upper, value)
    rooms = upper.rooms_map.rooms
    #          x,    y,   q, room of the rounded cell
    cases = [(16.0, 6.0, 0, "G"),    # the start, in the corridor
             (5.49, 4.2, 3, "r"),    # (5, 4): the red door cell
             (5.51, 5.0, 3, "G"),    # (6, 5): corridor, past the red door's column
             (3.5, 5.0, 1, "r"),     # rint(3.5) = 4 (half to even): (4, 5), red
             (2.5, 5.0, 1, "G"),     # rint(2.5) = 2: (2, 5), corridor
             (1.0, 1.0, 7, "g"), (16.4, 4.4, 2, "b"), (15.0, 2.0, 5, "y"), (10.6, 4.0, 4, "G")]
    for x, y, q, letter in cases:
        obs = {"state": np.array([x, y, 0.0, 1.0, 0.0, 0.0], dtype=np.float32), "automaton": q}
        assert potential(obs) == value[rooms.index(letter) * n_q + q], (x, y, q, letter)


def _tiny_figure(root: Path) -> None:
    folder = root / "experiments" / "fig6-as-reference"
    folder.mkdir(parents=True)
    terminal = {**CONTINUOUS["algorithm"], "timeout_terminal": True}
    one = {**terminal, "passive": False}
    abstract = {"name": "abstract", "env": {"kind": "abstract_rooms", "map": CORRIDOR, "start": "a", "time_limit": 10},
                "task": {"kind": "reach", "goal": "b"},
                "algorithm": {"kind": "q_learning", "total_steps": 500, "gamma": 0.9},
                "evaluation": {"interval": 250, "episodes": 2}}
    # batch_seeds 2: a seed pair per trial (the same runs as alone), so fewer trials start.
    arms = {"r0-plain": {"name": "as-reference-plain", "runs": 2, "batch_seeds": 2,
                         "levels": [{**CONTINUOUS, "algorithm": terminal}]},
            "r1-shaped": {"name": "as-reference-shaped", "runs": 2, "batch_seeds": 2,
                          "levels": [GRID, {**CONTINUOUS, "algorithm": one, "shaping": {"from": "grid"}}]},
            "r2-shaped-abstract": {"name": "as-reference-shaped-abstract", "runs": 1,
                                   "levels": [abstract, {**CONTINUOUS, "algorithm": one,
                                                         "shaping": {"from": "abstract"}}]}}
    for file, exp in arms.items():
        (folder / f"{file}.yaml").write_text(yaml.safe_dump(exp, sort_keys=False))


def test_reproduce_fig6_as_reference_on_a_tiny_profile(tmp_path, monkeypatch, capsys):
    _tiny_figure(tmp_path)
    reproduce_here(tmp_path, monkeypatch, capsys, "fig6-as-reference", 5)
    figures = Path("runs/figures")
    lines = (figures / "fig6-as-reference-table.csv").read_text().splitlines()
    assert [line.split(",")[:3] for line in lines[1:]] == [
        ["as-reference-plain", "single", "2"], ["as-reference-shaped", "single", "2"],
        ["as-reference-shaped-abstract", "single", "1"]]
    assert (figures / "fig6-as-reference.png").is_file()
    # The shaped arms' curves are shifted by their upper level's steps: 3000 (grid) and 500 (abstract).
    for name, offset in (("as-reference-shaped", 3000), ("as-reference-shaped-abstract", 500)):
        rows = read_csv(Path(f"runs/{name}/seed0/logs/continuous/evaluation.csv"))
        assert rows[-1]["total_step"] - rows[-1]["step"] == offset
    comparison = (figures / "fig6-as-reference-comparison.csv").read_text().splitlines()
    header = comparison[0].split(",")
    rows = [dict(zip(header, line.split(","))) for line in comparison[1:]]
    assert [(r["experiment"], r["measure"]) for r in rows] == [
        (arm, m) for arm in ("as-reference-shaped", "as-reference-shaped-abstract")
        for m in ("final_success", "first_95", "first_95_total", "goal_episodes", "success_auc")]
    for r in rows:
        assert float(r["p_better_low"]) <= float(r["p_better"]) <= float(r["p_better_high"])
        assert 0.0 < float(r["rank_test_p"]) <= 1.0
        if r["measure"] == "final_success":  # each seed's final greedy success of its one member, from final.csv
            finals = [read_final(Path(f"runs/{r['experiment']}/seed{s}/logs/continuous/final.csv"))
                      for s in range(int(r["seeds"]))]
            assert [f[0]["member"] for f in finals] == ["single"] * int(r["seeds"])
            assert r["per_seed"] == " ".join(_show(f[0]["success_rate"]) for f in finals)
            assert int(r["learned"]) == sum(f[0]["success_rate"] >= 0.9 for f in finals)
    goal = next(r for r in rows if r["experiment"] == "as-reference-shaped" and r["measure"] == "goal_episodes")
    common = int(goal["common_step"])
    expected = [sum(int(e["success"]) for e in read_csv(Path(f"runs/as-reference-shaped/seed{s}/logs/continuous/"
                                                             "episodes.csv")) if e["step"] <= common)
                for s in range(2)]
    assert goal["per_seed"] == " ".join(map(str, expected))
    assert (figures / "fig6-as-reference-comparison.md").read_text().startswith(
        "| experiment | baseline | measure | seeds learned")
    # The same first step in total_step: the shaped arm's is its level step shifted by the grid level's 3000 steps.
    first = {r["measure"]: r for r in rows if r["experiment"] == "as-reference-shaped"}
    for level, total in zip(first["first_95"]["per_seed"].split(), first["first_95_total"]["per_seed"].split()):
        assert total == level == "never" or int(total) == int(level) + 3000
    for s in range(2):  # the area under the greedy success curve: the mean success of the evaluations to the step
        rows_s = read_csv(Path(f"runs/as-reference-shaped/seed{s}/logs/continuous/evaluation.csv"))
        auc = np.mean([r["success_rate"] for r in rows_s if r["step"] <= common])
        assert first["success_auc"]["per_seed"].split()[s] == _show(float(auc))
