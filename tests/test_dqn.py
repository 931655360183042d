"""Deep level: network, active/passive loss, replay, tiny end-to-end learning, checkpoints, restore, resume."""

import copy
import json
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import gymnasium as gym
import numpy as np
import pytest
import torch

from multinav.config import ConfigError, EnvConfig, EvaluationConfig, ShapingConfig, TaskConfig, from_dict, to_dict
from multinav.envs.factory import make_env
from multinav.evaluation import read_csv
from multinav.levels import LevelConfig, LevelContext
from multinav.rllib import level as deep
from multinav.rllib.checkpoints import MODULE_SUBDIR, checkpoint_checksums, latest_checkpoint, list_checkpoints
from multinav.rllib import policy as deep_policy
from multinav.rllib.policy import load_module, load_policy, obs_batch
from multinav.rllib.seeds import evaluation_seeds
from multinav.rllib.batch import run_level
from multinav.rllib.config import DQNConfig
from multinav.rllib.module import ActivePassiveQModule, StackedDuelingQNet
from multinav.rllib.replay import PrioritizedReplay, _find_leaves

torch.set_num_threads(1)

# A 3-wide corridor, 3 rows of room a below the goal row b; start (2, 4) facing up (θ = 90°). With v ≤ 0.6 and
# +0.2 per ACCELERATE the largest displacement after k steps is 0.2, 0.6, 1.2, 1.8, 2.4, 3.0: the goal row needs
# y < 1.5 (rint(1.5) = 2), a displacement > 2.5, so the optimum is 6 steps (accelerate 3 times, then coast).
CORRIDOR = "#####\n#bbb#\n#aaa#\n#aaa#\n#aaa#\n#####"
OPTIMAL_LENGTH = 6


@pytest.fixture(autouse=True, scope="module")
def no_ray_left_running():
    yield
    import ray

    if ray.is_initialized():  # run_level never starts Ray; shut down anything a failing test may have left
        ray.shutdown()


def corridor_level(total_steps, shaped, eval_interval=500, **algo):
    defaults = dict(gamma=0.9, learning_rate=1e-3, learning_starts=200, buffer_size=5000, epsilon=1.0,
                    epsilon_end=0.1, updates_per_step=4, target_update_interval=200, checkpoint_interval=1000)
    defaults.update(algo)
    cfg = DQNConfig(total_steps=total_steps, epsilon_decay_steps=total_steps * 3 // 4, **defaults)
    return LevelConfig(
        name="continuous",
        env=EnvConfig(kind="continuous_rooms", map=CORRIDOR, start=[2, 4], fail_p=0.0, time_limit=30),
        task=TaskConfig(kind="reach", goal="b"), algorithm=cfg,
        shaping=ShapingConfig(source="grid") if shaped else None,
        evaluation=EvaluationConfig(interval=eval_interval, episodes=2))


def corridor_potential(obs):
    """A grid-level-like Φ: γ^(rows to the goal), 0 once the episode is over (automaton left q0)."""
    if int(obs["automaton"]) != 0:
        return 0.0
    return 0.9 ** (int(np.rint(obs["state"][1])) - 1)


def context(level, tmp, seed=3, report=lambda row: None):
    potential = corridor_potential if level.shaping is not None else None
    return LevelContext(level, np.random.SeedSequence(seed), tmp / "logs", tmp / "models",
                        lambda: make_env(level.env, level.task, "levels.continuous"), potential, 100, report)


# ================================================================================================== config
def test_config_from_yaml_dict_and_errors():
    cfg = from_dict(DQNConfig, {"total_steps": 5000, "priority_from": "max"}, "levels.continuous.algorithm")
    assert cfg.kind == "dqn" and cfg.total_steps == 5000 and cfg.updates_per_step == 4
    assert cfg.epsilon_at(0) == 0.85 and cfg.epsilon_at(5000) == pytest.approx(0.05)
    with pytest.raises(ConfigError, match=r"levels\.continuous\.algorithm\.gamma"):
        from_dict(DQNConfig, {"gamma": 1.5}, "levels.continuous.algorithm")
    with pytest.raises(ConfigError, match=r"algorithm\.priority_from"):
        from_dict(DQNConfig, {"priority_from": "both"}, "algorithm")
    import subprocess
    import sys

    code = "import sys, multinav.rllib.config; assert 'ray' not in sys.modules and 'torch' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)  # configs load without Ray or torch


# ================================================================================================== network
def test_block_selection_uses_only_the_automaton_states_block():
    net = StackedDuelingQNet(members=2, state_dim=6, n_automaton=4, n_actions=6, hiddens=[8, 8], block_units=4,
                             seed=0)
    x = torch.randn(7, 6)
    q = torch.tensor([0, 1, 2, 3, 2, 1, 0])
    out = net(x, q)
    assert out.shape == (2, 7, 6)
    # Reference computation with an explicit per-row block.
    h = x.unsqueeze(0).expand(2, 7, 6)
    for w, b in zip(net.weights, net.biases):
        h = torch.relu(torch.baddbmm(b, h, w))
    for m in range(2):
        for i in range(7):
            z = torch.relu(h[m, i] @ net.block_w[m, q[i]] + net.block_b[m, q[i]])
            o = z @ net.head_w[m] + net.head_b[m, 0]
            expected = o[0] + o[1:] - o[1:].mean()
            torch.testing.assert_close(out[m, i], expected)
    # Changing block 3 does not change rows in other automaton states.
    with torch.no_grad():
        net.block_w[:, 3] += 1.0
        net.block_b[:, 3] += 1.0
    out2 = net(x, q)
    keep = q != 3
    torch.testing.assert_close(out2[:, keep], out[:, keep])
    assert not torch.allclose(out2[:, ~keep], out[:, ~keep])
    # Members are independent.
    with torch.no_grad():
        net.head_w[1] += 1.0
    torch.testing.assert_close(net(x, q)[0], out2[0])


def _learner(members, reward_columns):
    obs_space = gym.spaces.Dict({"state": gym.spaces.Box(-10, 10, (6,), np.float32),
                                 "automaton": gym.spaces.Discrete(3)})
    cfg = DQNConfig(learning_rate=1e-2, target_update_interval=1)
    return deep.build_learner(cfg, obs_space, gym.spaces.Discrete(6), members, reward_columns, init_seed=0)


def _crafted_batch(n=64):
    rng = np.random.default_rng(0)
    t = torch.from_numpy
    state = t(rng.normal(size=(n, 6)).astype(np.float32))
    automaton = t(rng.integers(0, 3, n))
    return {"obs": {"state": state, "automaton": automaton},
            "new_obs": {"state": state.clone(), "automaton": automaton.clone()},
            "actions": t(rng.integers(0, 6, n)), "rewards": torch.ones(n), "shaped_rewards": -torch.ones(n),
            "terminateds": torch.ones(n), "weights": torch.ones(n)}


def test_passive_learns_true_reward_active_learns_shaped_reward():
    from ray.rllib.policy.sample_batch import MultiAgentBatch, SampleBatch
    from ray.rllib.utils.metrics import NUM_ENV_STEPS_SAMPLED_LIFETIME

    learner = _learner(2, ["shaped_rewards", "rewards"])
    module = learner.module["default_policy"].unwrapped()
    batch = _crafted_batch()
    # TD errors of the first minibatch: |Q(s,a) − r_member| with terminal rows, for each member.
    with torch.no_grad():
        q0 = module.qnet(batch["obs"]["state"], batch["obs"]["automaton"])
    q_taken = q0.gather(-1, batch["actions"].view(1, -1, 1).expand(2, -1, 1)).squeeze(-1)
    for i in range(150):
        learner.update(batch=MultiAgentBatch({"default_policy": SampleBatch(copy.copy(batch))}, env_steps=64),
                       minibatch_size=64, num_epochs=1, timesteps={NUM_ENV_STEPS_SAMPLED_LIFETIME: i},
                       _no_metrics_reduce=True)
        td = learner.pop_td_errors()
        if i == 0:
            torch.testing.assert_close(td[0], (q_taken[0] + 1).abs())  # active: shaped reward −1
            torch.testing.assert_close(td[1], (q_taken[1] - 1).abs())  # passive: true reward +1
    with torch.no_grad():
        q = module.qnet(batch["obs"]["state"], batch["obs"]["automaton"])
    q_taken = q.gather(-1, batch["actions"].view(1, -1, 1).expand(2, -1, 1)).squeeze(-1)
    assert q_taken[0].mean() == pytest.approx(-1.0, abs=0.1)
    assert q_taken[1].mean() == pytest.approx(1.0, abs=0.1)
    assert learner.num_sgd_steps == [150]


def test_gradient_clipping_is_per_member():
    from multinav.rllib.learner import clip_per_member_

    grads = [torch.stack([torch.full((3, 4), 20.0), torch.full((3, 4), 0.01)]), torch.stack([torch.ones(5),
                                                                                              torch.zeros(5)])]
    before = [g.clone() for g in grads]
    norms = clip_per_member_(grads, 40.0)
    assert norms[0] == pytest.approx(float(torch.sqrt(torch.tensor(12 * 400.0 + 5))))
    total0 = torch.sqrt(sum((g[0] ** 2).sum() for g in grads))
    assert float(total0) == pytest.approx(40.0, rel=1e-4)  # member 0 clipped to 40
    torch.testing.assert_close(grads[0][1], before[0][1])  # member 1 untouched (norm < 40)


def test_the_trainer_flushes_denormal_adam_moments_to_zero(tmp_path):
    """A moment decaying through the denormal range (x86 is ~30x slower there) becomes 0 in the training thread."""
    torch.set_flush_denormal(False)
    tiny = torch.tensor([1e-39])
    assert float(tiny * 0.9) > 0.0  # a denormal product, without flushing
    trainer = deep.DeepLevelTrainer(context(corridor_level(400, shaped=True, learning_starts=100), tmp_path))
    assert float(tiny * 0.9) == 0.0
    trainer.train_until(300)
    optimizer = trainer.learner.get_optimizer(trainer.learner.module_id)
    moments = [s[k] for s in optimizer.state.values() for k in ("exp_avg", "exp_avg_sq")]
    assert moments and all(bool(((m == 0) | (m.abs() >= torch.finfo(torch.float32).tiny)).all()) for m in moments)


# ================================================================================================== replay
def test_prioritized_replay_sampling_and_weights():
    buf = PrioritizedReplay(10, 6, alpha=1.0, beta=1.0)
    for i in range(10):
        buf.add(np.full(6, i), 0, i % 6, 0.0, 0.0, np.zeros(6), 0, 0.0)
    buf.update_priorities(np.arange(10), np.r_[np.full(9, 1.0), 9.0] - 1e-6)
    rng = np.random.default_rng(0)
    idx, w = buf.sample(2000, 10, rng)
    freq = np.bincount(idx, minlength=10) / len(idx)
    np.testing.assert_allclose(freq[:9], 1 / 18, atol=0.01)  # priorities 1 (×9) and 9: P = 1/18 and 1/2
    assert freq[9] == pytest.approx(0.5, abs=0.02)
    # w = (N·P)^−β / max w: rows with P = 1/18 get weight 1, the heavy row (1/18)/(1/2) = 1/9.
    assert w[idx == 9].max() == pytest.approx(1 / 9, rel=1e-5) and w[idx != 9].min() == pytest.approx(1.0)
    state = buf.get_state()
    other = PrioritizedReplay(10, 6, alpha=1.0, beta=1.0)
    other.set_state(state)
    np.testing.assert_array_equal(other.sample(5, 10, np.random.default_rng(1))[0],
                                  buf.sample(5, 10, np.random.default_rng(1))[0])



def test_the_tree_walk_finds_the_leaf_whose_prefix_sum_first_exceeds_the_mass():
    # Integer priorities: every sum is exact, so the leaf is the one np.searchsorted finds on the prefix sums, on the
    # boundaries (a mass equal to a prefix sum belongs to the next non-empty leaf) and past empty leaves too.
    buf = PrioritizedReplay(1000, 2, alpha=1.0)
    rng = np.random.default_rng(3)
    priority = rng.integers(0, 4, size=1000).astype(float)
    buf.sum_tree[buf.leaves:buf.leaves + 1000] = priority
    for level in range(buf.depth - 1, -1, -1):
        nodes = np.arange(1 << level, 2 << level)
        buf.sum_tree[nodes] = buf.sum_tree[2 * nodes] + buf.sum_tree[2 * nodes + 1]
    prefix = np.cumsum(priority)
    mass = np.r_[rng.random(3000) * prefix[-1], prefix[prefix < prefix[-1]], 0.0]
    np.testing.assert_array_equal(_find_leaves(buf.sum_tree, mass, buf.depth) - buf.leaves,
                                  np.searchsorted(prefix, mass, side="right"))


def test_gathering_into_given_arrays_gives_the_rows_gather_returns():
    buf = PrioritizedReplay(50, 3)
    for i in range(50):
        buf.add(np.full(3, i), i % 7, i % 5, 0.5 * i, -i, np.full(3, -i), (i + 1) % 7, float(i % 2))
    indices = np.random.default_rng(0).integers(0, 50, size=40)
    out = {name: np.empty((2, 40, *column.shape[1:]), dtype=column.dtype) for name, column in buf.data.items()}
    buf.gather(indices, out={name: array[1] for name, array in out.items()})
    for name, rows in buf.gather(indices).items():
        np.testing.assert_array_equal(out[name][1], rows)


# ================================================================================================== end to end
@pytest.fixture(scope="module")
def trained_corridor(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("corridor")
    level = corridor_level(3000, shaped=True)
    rows = []
    # Seed 5: of seeds 3 to 10 the passive policy is optimal at 3000 steps for 3, 5, 6, 9 and 10 (the others one or
    # two steps longer); with torch's grouped matmul for the per-state layer (other float rounding), for 4, 5 and 6.
    result = run_level(context(level, tmp, seed=5, report=rows.append))
    return level, tmp, rows, result


def test_tiny_run_learns_optimal_passive_policy(trained_corridor):
    import ray

    level, tmp, rows, result = trained_corridor
    assert not ray.is_initialized()  # a local learner: no Ray cluster of its own
    assert result.steps == 3000 and [r["step"] for r in rows] == list(range(0, 3001, 500))
    final = rows[-1]
    assert final["success_rate"] == 1.0 and final["length_mean"] == OPTIMAL_LENGTH
    assert final["return_mean"] == pytest.approx(0.9 ** (OPTIMAL_LENGTH - 1))
    assert final["total_step"] == 3100  # step offset of the levels above
    logged = read_csv(tmp / "logs" / "evaluation.csv")
    assert [r["step"] for r in logged] == [r["step"] for r in rows]
    meta = json.loads((latest_checkpoint(tmp / "models") / "meta.json").read_text())
    assert meta["members"] == 2 and meta["output_member"] == "passive"
    module = load_module(tmp / "models")  # V̂* of the output member at the start: between 0.9^(length-1) and 1
    with torch.no_grad():
        q = module.q_values(obs_batch({"state": np.array([2, 4, 0, 1, 0, 0], np.float32), "automaton": 0})["obs"])
    assert 0.3 < float(q[module.output_member].max()) < 1.0


def test_restore_reproduces_logged_evaluation(trained_corridor):
    level, tmp, rows, _ = trained_corridor
    by_step = {r["step"]: r for r in read_csv(tmp / "logs" / "evaluation.csv")}
    checkpoints = list_checkpoints(tmp / "models")
    assert [int(p.name.split("_")[1]) for p in checkpoints] == [2000, 3000]  # keeps the last two
    for ckpt in checkpoints:
        step = int(ckpt.name.split("_")[1])
        episodes = deep_policy.test_episodes(level, ckpt, None, None)
        lengths = [e[0] for e in episodes]
        assert np.mean(lengths) == by_step[step]["length_mean"]
        assert np.mean([e[1] for e in episodes]) == pytest.approx(by_step[step]["return_mean"], abs=1e-12)
        assert np.mean([e[2] for e in episodes]) == by_step[step]["success_rate"]
    # The run seed (what `multinav test` passes) and the level's SeedSequence give the stored stream's episodes;
    # asking for more episodes keeps the logged ones first; another run seed gives other episodes' seeds.
    logged = deep_policy.test_episodes(level, checkpoints[-1])
    assert deep_policy.test_episodes(level, checkpoints[-1], 2, 4) == logged
    assert deep_policy.test_episodes(level, checkpoints[-1], 2, np.random.SeedSequence(4)) == logged
    assert deep_policy.test_episodes(level, checkpoints[-1], 5, 4)[:2] == logged
    ckpt_seed = json.loads((checkpoints[-1] / "meta.json").read_text())["eval_seed"]
    assert evaluation_seeds(np.random.SeedSequence(5, spawn_key=tuple(ckpt_seed["spawn_key"])), 3000, 2) != \
        evaluation_seeds(np.random.SeedSequence(4, spawn_key=tuple(ckpt_seed["spawn_key"])), 3000, 2)


def test_checkpoint_restore_gives_identical_greedy_actions(tmp_path):
    level = corridor_level(600, shaped=True, learning_starts=100, updates_per_step=1)
    trainer = deep.DeepLevelTrainer(context(level, tmp_path))
    run, = trainer.runs
    trainer.train_until(400)
    ckpt = trainer.save_checkpoint(run)
    policy = load_policy(ckpt)
    assert isinstance(policy.module, ActivePassiveQModule) and policy.module.output_member == 1
    rng = np.random.default_rng(0)
    for _ in range(200):
        obs = {"state": rng.uniform([1, 1, -1, -1, -0.6, -0.6], [3, 4, 1, 1, 0.6, 0.6]).astype(np.float32),
               "automaton": int(rng.integers(0, 3))}
        assert policy(obs) == trainer.output_action(run, obs)
        with torch.no_grad():
            torch.testing.assert_close(policy.module.q_values(obs_batch(obs)["obs"]),
                                       trainer.module.q_values(obs_batch(obs)["obs"]), rtol=0, atol=0)


@pytest.mark.parametrize("tandem", [True, False])
def test_a_tandem_trains_its_passive_learner_on_the_acting_ones_reward(tmp_path, tandem):
    """``tandem`` (no shaping): two members on the true reward, so a passive member made equal to the active one
    stays equal through further updates (same minibatches, same reward, same maths); with shaping (Algorithm 1's
    pair, the control) the active member's reward is r + F and the copies part."""
    level = corridor_level(400, shaped=not tandem, learning_starts=100, updates_per_step=1, tandem=tandem)
    trainer = deep.DeepLevelTrainer(context(level, tmp_path))
    assert trainer.members == 2 and trainer.reward_columns == (["rewards", "rewards"] if tandem else
                                                               ["shaped_rewards", "rewards"])
    trainer.train_until(150)
    optimizer = trainer.learner.get_optimizer(trainer.learner.module_id)
    with torch.no_grad():
        for net in (trainer.module.qnet, trainer.module.target_qnet):
            for param in net.parameters():
                param[1] = param[0]
        for state in optimizer.state.values():
            for key in ("exp_avg", "exp_avg_sq", "step"):
                state[key][1] = state[key][0]
    updates = trainer.learner.num_sgd_steps[0]
    trainer.train_until(250)
    assert trainer.learner.num_sgd_steps[0] == updates + 100  # 4 SGD steps every 4 env steps
    same = [torch.equal(param[0], param[1]) for param in trainer.module.qnet.parameters()]
    assert all(same) if tandem else not all(same)
    with pytest.raises(ConfigError, match="tandem: is for a level without shaping"):
        from_dict(LevelConfig, {**to_dict(corridor_level(400, shaped=True, tandem=True))}, "levels.continuous")


@pytest.mark.parametrize("network", ["paper", "reference"])
def test_a_tandems_acting_member_is_plain_dqn_given_its_initial_weights(tmp_path, network):
    """The passive member of a tandem changes nothing for the acting one (priorities from the acting learner): with
    plain DQN's initial weights it makes plain DQN's updates, on the same env steps and minibatches. Bit for bit on
    the C++ kernels; on the reference network's torch ops a module of 2 members rounds differently from one of 1."""
    kw = dict(learning_starts=100, updates_per_step=1, network=network, priority_from="active")
    plain = deep.DeepLevelTrainer(context(corridor_level(400, shaped=False, **kw), tmp_path / "plain"))
    tandem = deep.DeepLevelTrainer(context(corridor_level(400, shaped=False, tandem=True, **kw), tmp_path / "tandem"))
    with torch.no_grad():
        for nets in ((plain.module.qnet, tandem.module.qnet), (plain.module.target_qnet, tandem.module.target_qnet)):
            for alone, pair in zip(*(net.parameters() for net in nets)):
                pair[0] = alone[0]
    initial = [param[0].detach().clone() for param in plain.module.qnet.parameters()]
    steps = 300 if network == "paper" else 104  # float rounding grows through Adam: compared after 8 SGD steps
    plain.train_until(steps)
    tandem.train_until(steps)
    assert plain.learner.num_sgd_steps == tandem.learner.num_sgd_steps == [steps - 96]  # 4 at step 100
    exact = network == "paper"
    for before, alone, pair in zip(initial, plain.module.qnet.parameters(), tandem.module.qnet.parameters()):
        assert not torch.equal(alone[0], before)  # every parameter was updated
        torch.testing.assert_close(pair[0], alone[0], rtol=0, atol=0 if exact else 1e-5)
    if exact:  # and so were the priorities, from the same TD errors
        np.testing.assert_array_equal(tandem.runs[0].replay.sum_tree, plain.runs[0].replay.sum_tree)


def test_unloadable_module_class_is_an_error(tmp_path):
    level = corridor_level(200, shaped=False, learning_starts=100, updates_per_step=1)
    trainer = deep.DeepLevelTrainer(context(level, tmp_path))
    trainer.train_until(120)
    ckpt = trainer.save_checkpoint(trainer.runs[0])
    ctor = ckpt / MODULE_SUBDIR / "class_and_ctor_args.pkl"
    # A pickle whose class lives in a module that does not exist (as another package version could have written:
    # its checksum recorded, so the checkpoint is intact, not damaged).
    ctor.write_bytes(b"\x80\x04}\x94\x8c\x05class\x94\x8c\x0fno_such_module_\x94\x8c\x03Cls\x94\x93\x94s.")
    meta = json.loads((ckpt / "meta.json").read_text())
    meta["checksums"] = checkpoint_checksums(ckpt)
    (ckpt / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(RuntimeError, match="cannot load the module class"):
        load_policy(ckpt)


@pytest.mark.parametrize("change", ["attribute", "class"])
def test_checkpoint_of_another_version_is_refused_in_one_line(tmp_path, change):
    """A checkpoint's pickled env from another multinav version (an attribute this code reads, or a class, it does
    not have) is refused naming the checkpoint and what differs, not left to fail at the first step."""
    import pickle

    from multinav.config import ConfigError

    level = corridor_level(200, shaped=False, learning_starts=100, updates_per_step=1)
    trainer = deep.DeepLevelTrainer(context(level, tmp_path))
    trainer.train_until(120)
    ckpt = trainer.save_checkpoint(trainer.runs[0])
    state = pickle.loads((ckpt / "trainer.pkl").read_bytes())
    if change == "attribute":
        env = pickle.loads(state["env"])
        name = sorted(vars(env))[0]
        delattr(env, name)  # as an older version, before the attribute existed, pickled it
        state["env"], expected = pickle.dumps(env), f"lacks {name} in the checkpoint"
    else:  # a class that this version does not have
        state["env"], expected = b"\x80\x04\x8c\x0fno_such_module_\x94\x8c\x03Env\x94\x93\x94.", "ModuleNotFoundError"
    (ckpt / "trainer.pkl").write_bytes(pickle.dumps(state))
    meta = json.loads((ckpt / "meta.json").read_text())
    meta["checksums"] = checkpoint_checksums(ckpt)  # intact, as that version wrote it
    (ckpt / "meta.json").write_text(json.dumps(meta))
    fresh = deep.DeepLevelTrainer(context(level, tmp_path / "other"))
    with pytest.raises(ConfigError, match="written by another version of multinav") as err:
        fresh.restore_checkpoints({0: ckpt})
    assert str(ckpt) in str(err.value) and expected in str(err.value) and "\n" not in str(err.value)


class Interrupt(Exception):
    pass


def test_resume_after_interruption_continues_exactly(tmp_path):
    level = corridor_level(800, shaped=False, learning_starts=100, updates_per_step=1, checkpoint_interval=200,
                           eval_interval=100)
    whole = tmp_path / "whole"
    run_level(context(level, whole))

    killed = tmp_path / "killed"

    def die_at_500(row):
        if row["step"] == 500:  # after the checkpoint at 400, before the one at 600
            raise Interrupt

    with pytest.raises(Interrupt):
        run_level(context(level, killed, report=die_at_500))
    assert [p.name for p in list_checkpoints(killed / "models")][-1] == "checkpoint_000000400"
    stray = killed / "models" / ".tmp_checkpoint_000000600_999"
    stray.mkdir()  # a half-written checkpoint of a killed save: removed on resume
    resumed_rows = []
    result = run_level(context(level, killed, report=resumed_rows.append))
    assert not stray.exists()
    assert result.steps == 800 and resumed_rows[0]["step"] == 500  # continued after the checkpoint at 400
    for name in ("evaluation.csv", "episodes.csv"):
        assert read_csv(killed / "logs" / name) == read_csv(whole / "logs" / name)
    a = load_module(whole / "models").state_dict()
    b = load_module(killed / "models").state_dict()
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)
    # A finished level called again does not train further.
    again = run_level(context(level, killed))
    assert again.steps == 800
    # Throughput after a restore counts from the restored step and SGD count (not from 0: a rate of 400 steps done
    # in the first second).
    probe = deep.DeepLevelTrainer(context(level, tmp_path / "probe"))
    probe.restore_checkpoints({0: list_checkpoints(killed / "models")[0]})
    run = probe.runs[0]
    assert run.step > 0 and run.timer[1:] == (run.step, probe.learner.num_sgd_steps[0]) and run.timer[2] > 0


# ================================================================================================== issue 7 pieces
def test_reference_network_selects_one_block_per_row_as_the_full_graph_does():
    from multinav.rllib.module import StackedReferenceQNet

    net = StackedReferenceQNet(members=2, state_dim=6, n_automaton=4, n_actions=6, hiddens=[8, 8], block_units=4,
                               seed=0)
    with torch.no_grad():  # non-trivial affine maps, so their indexing is checked too
        for p in (*net.scales, net.block_scale):
            p.uniform_(0.5, 1.5)
        for p in (*net.shifts, net.block_shift):
            p.uniform_(-0.2, 0.2)
    x, q = torch.randn(7, 6), torch.tensor([0, 1, 2, 3, 2, 1, 0])
    out = net(x, q)
    assert out.shape == (2, 7, 6)
    relu = torch.relu
    for m in range(2):
        for i in range(7):  # the reference's graph row by row: every block computed, then the row's one taken
            h = x[i]
            for w, b, s, t in zip(net.weights, net.biases, net.scales, net.shifts):
                h = relu(h @ w[m] + b[m, 0]) * s[m, 0] + t[m, 0]
            blocks = [relu(h @ net.block_w[m, d] + net.block_b[m, d]) * net.block_scale[m, d]
                      + net.block_shift[m, d] for d in range(4)]
            outs = [relu(blocks[d] @ net.out_w[m, d] + net.out_b[m, d]) for d in range(4)]
            z = outs[int(q[i])]
            v = relu(z @ net.value_hidden_w[m] + net.value_hidden_b[m, 0]) @ net.value_w[m] + net.value_b[m, 0]
            a = relu(z @ net.adv_hidden_w[m] + net.adv_hidden_b[m, 0]) @ net.adv_w[m] + net.adv_b[m, 0]
            torch.testing.assert_close(out[m, i], v + a - a.mean())


def test_episode_schedule_counts_sgd_steps_per_episode_and_syncs_targets_by_env_steps(tmp_path):
    level = corridor_level(1200, shaped=True, update_on="episodes", updates_per_episode=16, learning_starts=300,
                           target_update_interval=250)
    trainer = deep.DeepLevelTrainer(context(level, tmp_path))
    trainer.train_until(1200)
    eligible = [e for e in trainer.runs[0].episodes if e["step"] >= 300]
    assert eligible and trainer.learner.num_sgd_steps == [16 * len(eligible)]
    first_update = eligible[0]["step"]
    # A sync at every multiple of 250 env steps once SGD has started, however the episodes fall.
    assert trainer.learner.num_target_updates == [len([s for s in range(250, 1201, 250) if s >= first_update])]


def test_both_members_are_evaluated_on_the_same_episodes(tmp_path):
    level = corridor_level(600, shaped=True, eval_interval=300)
    trainer = deep.DeepLevelTrainer(context(level, tmp_path))
    with torch.no_grad():  # make the active member's greedy policy differ from the passive one's: never move
        trainer.module.qnet.head_w[0].zero_()
        trainer.module.qnet.head_b[0] = torch.tensor([0.0, 0, 0, 0, 0, 0, 1.0])  # NoOp is the last action
    run, = trainer.runs
    row = trainer.evaluate(run)
    assert row["active_length_mean"] == 30 and row["active_success_rate"] == 0  # time limit, never the goal
    assert set(deep.DEEP_COLUMNS) <= set(row)
    passive = trainer.greedy_episodes(run, lambda obs: trainer.output_action(run, obs), 2)
    assert row["length_mean"] == passive["length_mean"]  # the same episode seeds at the same step
    plain = deep.DeepLevelTrainer(context(corridor_level(600, shaped=False), tmp_path / "plain"))
    row = plain.evaluate(plain.runs[0])
    assert [row[f"active_{k}"] for k in ("length_mean", "success_rate", "return_mean")] == \
        [row[k] for k in ("length_mean", "success_rate", "return_mean")]


def test_timeouts_can_be_terminal_as_in_rllib_1_13(tmp_path):
    for terminal in (False, True):
        level = corridor_level(100, shaped=False, timeout_terminal=terminal, epsilon=1.0, epsilon_end=1.0)
        trainer = deep.DeepLevelTrainer(context(level, tmp_path / str(terminal)))
        trainer.train_until(100)
        run, = trainer.runs
        timeouts = [e["step"] - 1 for e in run.episodes if not e["success"]]  # replay row of the last step
        assert timeouts
        assert all(run.replay.data["terminated"][i] == float(terminal) for i in timeouts)


def test_a_checkpoint_in_the_layout_before_batched_seeds_is_refused_in_one_line():
    """Before: module and optimiser converted the old layout on load (code kept for no committed result)."""
    from multinav.rllib.learner import MemberAdam
    from multinav.rllib.module import OLD_LAYOUT

    net = StackedDuelingQNet(members=2, state_dim=6, n_automaton=4, n_actions=6, hiddens=[8, 8], block_units=4,
                             seed=0)
    state = net.state_dict()
    members, states, fan_in, units = state["block_w"].shape
    old = {**state, "block_w": state["block_w"].permute(0, 2, 1, 3).reshape(members, fan_in, states * units)}
    with pytest.raises(ValueError) as err:
        net.load_state_dict(old)
    assert str(err.value) == OLD_LAYOUT and "\n" not in OLD_LAYOUT
    optimizer = MemberAdam(list(net.parameters()), 2, lr=1e-3, eps=1e-8, fused=True)
    saved = optimizer.state_dict()
    saved["state"] = {0: {"step": torch.tensor(3.0), "exp_avg": torch.zeros_like(net.weights[0]),
                          "exp_avg_sq": torch.zeros_like(net.weights[0])}}  # torch's Adam: one step count
    with pytest.raises(ValueError, match="^the checkpoint was written by an older multinav"):
        optimizer.load_state_dict(saved)
