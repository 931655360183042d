"""Seeds of a deep level trained together in one stacked module: each member's update equals its update alone, a
seed of a batch writes what it writes alone, a batch resumes (seeds at different steps catch up), a seed restores
alone from a batch's checkpoint."""

import json
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import pytest
import torch

from multinav.evaluation import read_csv
from multinav.rllib import level as deep
from multinav.rllib.checkpoints import latest_checkpoint, list_checkpoints
from multinav.rllib import policy as deep_policy
from multinav.rllib.policy import load_module, obs_batch
from multinav.rllib.algorithm import train_levels
from test_dqn import context, corridor_level

torch.set_num_threads(1)
SEEDS = (3, 4, 5)


def files(run_dir):
    return sorted(str(p.relative_to(run_dir)) for p in run_dir.rglob("*") if p.is_file())


def member_state(trainer, group):
    """Every tensor of a seed's members: online and target nets, Adam's moments and counts."""
    m = trainer.members
    part = slice(group * m, (group + 1) * m)
    state = {k: v[part].clone() for k, v in trainer.module.state_dict().items()}
    optimizer = trainer.learner.get_optimizer(trainer.learner.module_id)
    for i, p in enumerate(optimizer.param_groups[0]["params"]):
        for key, value in optimizer.state.get(p, {}).items():
            state[f"adam.{i}.{key}"] = value[part].clone()
    return state


@pytest.mark.parametrize("shaped, network", [(True, "paper"), (False, "paper"), (True, "reference")])
def test_one_batched_update_equals_each_seeds_update_alone(tmp_path, shaped, network):
    level = corridor_level(1000, shaped=shaped, learning_starts=300, updates_per_step=2, network=network)
    alone = [deep.DeepLevelTrainer(context(level, tmp_path / f"alone{s}", seed=s)) for s in SEEDS]
    batch = deep.DeepLevelTrainer([context(level, tmp_path / f"batch{s}", seed=s) for s in SEEDS])
    assert batch.module.qnet.members == len(SEEDS) * alone[0].members
    for trainer in (*alone, batch):
        trainer.train_until(299)  # the replay filled, no update yet
    for g, trainer in enumerate(alone):  # group g of the batch is seed g's module, weight for weight
        for key, value in member_state(trainer, 0).items():
            torch.testing.assert_close(member_state(batch, g)[key], value, rtol=0, atol=0)

    for trainer in alone:
        trainer.update(trainer.runs, 8)
    batch.update(batch.runs, 8)
    for g, trainer in enumerate(alone):
        for key, value in member_state(trainer, 0).items():
            torch.testing.assert_close(member_state(batch, g)[key], value)  # float tolerance
        np.testing.assert_allclose(batch.runs[g].replay.sum_tree, trainer.runs[0].replay.sum_tree, rtol=1e-6)
        assert batch.learner.num_sgd_steps[g] == trainer.learner.num_sgd_steps[0] == 8

    # Seed 1 alone is due (an episode ended, or it catches up): the other seeds' members do not move at all.
    before = [member_state(batch, g) for g in range(len(SEEDS))]
    batch.update([batch.runs[1]], 8)
    alone[1].update(alone[1].runs, 8)
    for g in (0, 2):
        for key, value in before[g].items():
            torch.testing.assert_close(member_state(batch, g)[key], value, rtol=0, atol=0)
    for key, value in member_state(alone[1], 0).items():
        torch.testing.assert_close(member_state(batch, 1)[key], value)
    assert batch.learner.num_sgd_steps == [8, 16, 8]


def test_a_seed_of_a_batch_writes_what_it_writes_alone(tmp_path):
    level = corridor_level(800, shaped=True, learning_starts=100, updates_per_step=1, checkpoint_interval=400,
                           eval_interval=200, target_update_interval=150)
    level.evaluation.final_episodes = 3
    batch_results = train_levels([context(level, tmp_path / "batch" / f"seed{s}", seed=s) for s in SEEDS[:2]])
    for s, batched in zip(SEEDS[:2], batch_results):
        alone, = train_levels([context(level, tmp_path / "alone" / f"seed{s}", seed=s)])
        a, b = tmp_path / "alone" / f"seed{s}", tmp_path / "batch" / f"seed{s}"
        assert files(a) == files(b) and "logs/final.csv" in files(a)
        # The same env episodes and evaluation seeds; here the whole runs agree (each update is the update alone).
        for name in ("episodes.csv", "evaluation.csv", "final.csv"):
            assert (b / "logs" / name).read_text() == (a / "logs" / name).read_text(), name
        timing = ("env_steps_per_s", "updates_per_s")
        learner_a, learner_b = ([{k: repr(v) for k, v in row.items() if k not in timing}  # repr: nan == nan
                                 for row in read_csv(d / "logs" / "learner.csv")] for d in (a, b))
        assert learner_b == learner_a
        for ckpt in list_checkpoints(a / "models"):
            meta_a = json.loads((ckpt / "meta.json").read_text())
            meta_b = json.loads((b / "models" / ckpt.name / "meta.json").read_text())
            assert meta_a["eval_seed"] == meta_b["eval_seed"] and meta_a["members"] == meta_b["members"] == 2
        assert batched.steps == alone.steps == 800
        obs = obs_batch({"state": np.array([2, 4, 0, 1, 0, 0], np.float32), "automaton": 0})["obs"]
        with torch.no_grad():  # the saved nets agree too
            q_a, q_b = (load_module(d / "models").q_values(obs) for d in (a, b))
        torch.testing.assert_close(q_b, q_a, rtol=1e-6, atol=0)


class Interrupt(Exception):
    pass


def test_a_batch_resumes_with_a_damaged_checkpoint_and_a_seed_restores_alone(tmp_path):
    level = corridor_level(800, shaped=True, learning_starts=100, updates_per_step=1, checkpoint_interval=200,
                           eval_interval=100)
    train_levels([context(level, tmp_path / "whole" / f"seed{s}", seed=s) for s in SEEDS[:2]])

    def die_at_500(row):
        if row.get("step") == 500:  # after the checkpoints at 400, before those at 600
            raise Interrupt

    killed = [context(level, tmp_path / "killed" / f"seed{s}", seed=s, report=die_at_500) for s in SEEDS[:2]]
    with pytest.raises(Interrupt):
        train_levels(killed)
    # Seed 3's newest checkpoint is damaged: it resumes from 200 and trains alone until it catches up with seed 4.
    models = tmp_path / "killed" / "seed3" / "models"
    replay = models / "checkpoint_000000400" / "replay.npz"
    replay.write_bytes(replay.read_bytes()[:1000])
    notices = []
    resumed = [context(level, tmp_path / "killed" / f"seed{s}", seed=s, report=notices.append) for s in SEEDS[:2]]
    train_levels(resumed)
    notice, = [row["message"] for row in notices if row.get("event") == "notice"]
    assert str(replay) in notice and "resuming from checkpoint_000000200" in notice
    for s in SEEDS[:2]:
        for name in ("evaluation.csv", "episodes.csv"):
            whole = read_csv(tmp_path / "whole" / f"seed{s}" / "logs" / name)
            assert read_csv(tmp_path / "killed" / f"seed{s}" / "logs" / name) == whole
    # A seed of a batch restores alone, as the module of that seed: it reproduces that seed's logged evaluation.
    for s in SEEDS[:2]:
        ckpt = latest_checkpoint(tmp_path / "killed" / f"seed{s}" / "models")
        module = load_module(ckpt)
        assert module.groups == 1 and module.members == 2
        last = read_csv(tmp_path / "whole" / f"seed{s}" / "logs" / "evaluation.csv")[-1]
        episodes = deep_policy.test_episodes(level, ckpt)
        assert np.mean([e[0] for e in episodes]) == last["length_mean"]
        assert np.mean([e[1] for e in episodes]) == pytest.approx(last["return_mean"], abs=1e-12)


def test_seeds_batch_into_trials_and_batching_is_not_identity(tmp_path):
    from multinav.config import to_dict
    from multinav.experiment import load_experiment
    from multinav.run_record import run_identity
    from multinav.runs import group_runs
    from test_deep_runs import write_experiment

    deep_exp = load_experiment(str(write_experiment(tmp_path, runs=7, batch_seeds=3)))
    pending = [(deep_exp, s) for s in deep_exp.run_seeds]
    assert [[s for _, s in trial] for trial in group_runs(pending, 2)] == [[0, 1, 2], [3, 4, 5], [6]]
    alone = load_experiment(str(write_experiment(tmp_path, runs=7, batch_seeds=1)))
    assert run_identity(to_dict(alone.for_seed(4))) == run_identity(to_dict(deep_exp.for_seed(4)))
    assert alone.run_dir(4) == deep_exp.run_dir(4)
    from multinav.config import ConfigError

    with pytest.raises(ConfigError, match="batch_seeds: must be in"):
        load_experiment(str(write_experiment(tmp_path, batch_seeds=0)))


def test_batch_seeds_default_is_3_on_steps_and_1_on_episodes(tmp_path):
    """Without ``batch_seeds``, seeds share trials of 3 when the deep level updates on env steps, and train alone
    when it updates on episodes (where batching was measured slower: hierarchy.py's comment)."""
    import yaml

    from multinav.experiment import load_experiment
    from multinav.runs import group_runs
    from test_deep_runs import write_experiment

    def trials(path):
        exp = load_experiment(str(path))
        return [[s for _, s in trial] for trial in group_runs([(exp, s) for s in exp.run_seeds], 2)]

    on_steps = write_experiment(tmp_path, runs=5)
    assert trials(on_steps) == [[0, 1, 2], [3, 4]]
    raw = yaml.safe_load(on_steps.read_text())
    raw["levels"][0]["algorithm"].update(update_on="episodes", updates_per_episode=16)
    on_episodes = tmp_path / "episodes.yaml"
    on_episodes.write_text(yaml.safe_dump(raw))
    assert trials(on_episodes) == [[0], [1], [2], [3], [4]]
    raw["batch_seeds"] = 2  # given, it is kept
    on_episodes.write_text(yaml.safe_dump(raw))
    assert trials(on_episodes) == [[0, 1], [2, 3], [4]]


def test_deep_trials_interleave_the_experiments_in_proportion_to_their_seeds():
    """An arm of 10 seeds starts two trials for each one of an arm of 5, so a figure stopped half way has every arm
    at the same share of its seeds (experiments/fig6-as-reference: 10, 5, 10, 5, 10, 5 seeds)."""
    from multinav.figures import figure_experiments
    from multinav.runs import group_runs

    experiments = figure_experiments("fig6-as-reference", "outputs")
    trials = group_runs([(exp, s) for exp in experiments for s in exp.run_seeds], 2)
    assert sorted((t[0][0].name, t[0][1]) for t in trials) == sorted(
        (exp.name, s) for exp in experiments for s in exp.run_seeds)  # each run once, one per trial
    first = [(t[0][0].name, t[0][1]) for t in trials[:9]]
    assert first == [("as-reference-plain", 0), ("ablation-plain-reference-network", 0), ("as-reference-shaped", 0),
                     ("as-reference-shaped-bootstrapped", 0), ("as-reference-shaped-abstract", 0),
                     ("as-reference-shaped-exact", 0), ("as-reference-plain", 1), ("as-reference-shaped", 1),
                     ("as-reference-shaped-abstract", 1)]
    for cut in range(1, len(trials) + 1):  # at any point, no arm is more than one trial ahead of its share
        for exp in experiments:
            started = sum(t[0][0].name == exp.name for t in trials[:cut])
            assert abs(started / exp.runs - cut / len(trials)) <= 1 / exp.runs + 1e-9
