"""ActivePassiveDQN as an RLlib algorithm: built from its config on an env of one's own and on a level, its result
dict, save / restore continuing exactly, the refusal of remote env runners, errors naming the field, and a Tune grid
by the registered name."""

import math
import operator
import os
import re
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import pytest
from ray.rllib.callbacks.callbacks import RLlibCallback

from multinav.config import ConfigError
from multinav.rllib import ActivePassiveDQN, ActivePassiveDQNConfig

SMALL = dict(lr=1e-3, learning_starts=100, buffer_size=2000, updates_per_step=1, target_update_interval=100,
             iteration_steps=200, greedy_episodes=2, epsilon_decay_steps=600)


@pytest.fixture(autouse=True, scope="module")
def no_ray_left_running():
    yield
    import ray

    if ray.is_initialized():
        ray.shutdown()


def upright(obs) -> float:
    """Φ on CartPole's observation: higher the more upright the pole."""
    return -abs(float(obs[2]))


def cartpole(potential=upright, seed=1, **training):
    return (ActivePassiveDQNConfig().environment("CartPole-v1").debugging(seed=seed)
            .training(potential=potential, **{**SMALL, **training}))


def test_train_returns_both_members_evaluations_and_rllib_counters():
    algo = cartpole().build_algo()
    try:
        first, second = algo.train(), algo.train()
    finally:
        algo.stop()
    assert first["training_iteration"] == 1 and second["training_iteration"] == 2
    assert second["env_runners"]["num_env_steps_sampled_lifetime"] == 400
    assert set(second["evaluation"]) == {"env_runners", "passive", "active"}
    assert second["evaluation"]["env_runners"] == second["evaluation"]["passive"]  # the output member, as RLlib's
    for member in second["evaluation"].values():
        assert member["episode_len_mean"] > 0 and member["episode_return_mean"] == member["episode_len_mean"]
        assert "success_rate" not in member  # CartPole does not say whether an episode succeeded
    learner = second["learners"]["default_policy"]
    # From step 100 on, 4 SGD steps every rollout_fragment_length = 4 env steps (the 400th included).
    assert learner["sgd_steps"] == 4 * len(range(100, 401, 4)) and math.isfinite(learner["loss_passive"])


def make_walk(env_config):
    """A walk on a line: +1 for a step right, -0.25 left; success at x = 3, which ends the episode, time limit 12;
    the env says whether an episode succeeded (``info["is_success"]``)."""
    import gymnasium as gym
    import numpy as np

    class WalkEnv(gym.Env):
        observation_space = gym.spaces.Box(-20.0, 20.0, (1,), dtype=np.float32)
        action_space = gym.spaces.Discrete(2)

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            self.x, self.t = 0, 0
            return np.array([0.0], dtype=np.float32), {}

        def step(self, action):
            self.x += 1 if action else -1
            self.t += 1
            terminated, truncated = self.x >= 3, self.t >= 12
            info = {"is_success": terminated} if terminated or truncated else {}
            return np.array([self.x], dtype=np.float32), 1.0 if action else -0.25, terminated, truncated, info

    return WalkEnv()


def test_results_are_rllibs_undiscounted_episode_return_and_success_where_the_env_defines_it():
    """env_runners/episode_return_mean is the mean undiscounted return of the iteration's training episodes, as
    summed here from the rewards in the replay buffer (every step of the iteration, in order)."""
    import numpy as np
    from ray.tune.registry import register_env

    register_env("test-walk", make_walk)
    algo = (ActivePassiveDQNConfig().environment("test-walk").debugging(seed=2)
            .training(potential=lambda obs: float(obs[0]), **SMALL).build_algo())
    try:
        result = algo.train()
        run = algo.trainer.runs[0]
        rewards = run.replay.data["reward"][:run.step]
        ends = np.cumsum([e["length"] for e in run.episodes])
        returns = [float(r.sum()) for r in np.split(rewards, ends)[:len(ends)]]
        lengths = [e["length"] for e in run.episodes]
        successes = [e["success"] for e in run.episodes]
    finally:
        algo.stop()
    runners = result["env_runners"]
    assert runners["num_episodes"] == len(returns) > 5
    assert runners["episode_return_mean"] == pytest.approx(np.mean(returns), abs=1e-9)
    assert runners["episode_len_mean"] == np.mean(lengths)
    assert runners["episode_discounted_return_mean"] != pytest.approx(runners["episode_return_mean"])
    assert runners["success_rate"] == np.mean(successes) and 0 < runners["success_rate"] < 1
    assert set(result["learners"]) == {"default_policy"}
    for member in result["evaluation"].values():  # env_runners, passive, active
        assert set(member) == {"episode_len_mean", "episode_return_mean", "episode_discounted_return_mean",
                               "success_rate"}


def test_evaluate_is_trains_evaluation_and_get_module_acts_as_the_output_member():
    """evaluate() at the step a train() ended on uses that evaluation's seeds: the same episodes, the same result;
    get_module()'s forward_inference gives the output (passive) member's greedy actions."""
    import numpy as np
    import torch

    algo = cartpole().build_algo()
    try:
        result = algo.train()
        assert algo.evaluate() == result["evaluation"]
        states = np.random.default_rng(0).normal(scale=0.1, size=(16, 4)).astype(np.float32)
        module = algo.get_module()
        actions = module.forward_inference({"obs": {"state": torch.from_numpy(states),
                                                    "automaton": torch.zeros(16, dtype=torch.long)}})["actions"]
        run = algo.trainer.runs[0]
        assert actions.tolist() == [algo.trainer.output_action(run, {"state": s, "automaton": 0}) for s in states]
        assert algo.get_module("other") is None
    finally:
        algo.stop()


def test_without_a_potential_it_is_plain_dueling_double_dqn():
    algo = cartpole(potential=None).build_algo()
    try:
        result = algo.train()
    finally:
        algo.stop()
    assert set(result["evaluation"]) == {"env_runners", "single"} and algo.trainer.members == 1


def test_a_restored_algorithm_continues_exactly(tmp_path, monkeypatch):
    """Save after one iteration, train on; the restored copy's next iteration is the original's, float for float
    (weights, Adam state, replay and its priorities, random streams, the running episode). Relative paths work
    (RLlib's pyarrow file system takes only absolute ones)."""
    monkeypatch.chdir(tmp_path)
    algo = cartpole().build_algo()
    try:
        algo.train()
        path = algo.save_to_path("ckpt")
        assert (tmp_path / "ckpt" / "learner" / "rl_module" / "default_policy" / "module_state.pkl").is_file()
        expected = [algo.train() for _ in range(2)]
    finally:
        algo.stop()
    for restored in (ActivePassiveDQN.from_checkpoint("ckpt"), None):
        if restored is None:  # restore_from_path on a fresh algorithm of the same config
            restored = cartpole().build_algo()
            restored.restore_from_path("ckpt")
        try:
            got = [restored.train() for _ in range(2)]
        finally:
            restored.stop()
        for e, g in zip(expected, got):
            assert g["training_iteration"] == e["training_iteration"]
            assert g["evaluation"] == e["evaluation"] and g["env_runners"] == e["env_runners"]
            keys = ("loss_active", "loss_passive", "td_abs_mean", "sgd_steps", "target_updates", "epsilon")
            assert {k: g["learners"]["default_policy"][k] for k in keys} == \
                {k: e["learners"]["default_policy"][k] for k in keys}


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """A checkpoint of one iteration of the CartPole config."""
    algo = cartpole().build_algo()
    try:
        algo.train()
        return Path(algo.save_to_path(tmp_path_factory.mktemp("saved") / "ckpt"))
    finally:
        algo.stop()


def test_a_flipped_byte_in_any_checkpoint_file_is_one_line_naming_it(saved, tmp_path):
    import shutil

    files = sorted(f.relative_to(saved) for f in saved.rglob("*") if f.is_file() and f.name != "meta.json")
    assert len(files) >= 10 and Path("algorithm_state.pkl") in files
    for i, name in enumerate(files):
        copy = tmp_path / f"copy{i}"
        shutil.copytree(saved, copy)
        data = bytearray((copy / name).read_bytes())
        data[len(data) // 2] ^= 0x01
        (copy / name).write_bytes(bytes(data))
        with pytest.raises(ConfigError, match=f"^from_checkpoint: damaged checkpoint {re.escape(str(copy / name))}: "
                                              "does not match its checksum") as err:
            ActivePassiveDQN.from_checkpoint(copy)
        assert "\n" not in str(err.value)
    algo = cartpole().build_algo()
    try:
        with pytest.raises(ConfigError, match=r"^restore_from_path: damaged checkpoint .*copy0/"):
            algo.restore_from_path(tmp_path / "copy0")
    finally:
        algo.stop()


def test_restoring_into_other_settings_is_refused_naming_them(saved):
    algo = cartpole(lr=0.1, buffer_size=3000).build_algo()
    try:
        with pytest.raises(ConfigError, match=r"^restore_from_path: .* was trained with other settings: training\.lr "
                                              r"0\.001 there, 0\.1 here; training\.buffer_size 2000 there, 3000 here"):
            algo.restore_from_path(saved)
        assert algo.trainer.runs[0].step == 0  # nothing of the checkpoint was loaded
    finally:
        algo.stop()


def test_a_level_env_takes_a_finished_runs_level_as_potential(rooms8_run):
    from multinav.envs.registration import register_envs

    register_envs()
    config = (ActivePassiveDQNConfig().environment("multinav/OfficeContinuous-v0", env_config={})
              .training(potential={"from": str(rooms8_run), "level": "grid"}, **SMALL))
    with pytest.raises(ConfigError, match=r"^training\.potential\.from: level 'grid' of .* does not fit this env"):
        config.build_algo()


def test_a_finished_runs_grid_level_shapes_the_continuous_office(tmp_path_factory):
    """Φ on the continuous office is V̂*_grid of the finished run at the rounded cell and the automaton state, F uses
    the run's γ, and the algorithm trains on it."""
    import gymnasium as gym
    import numpy as np

    from conftest import finished_run
    from multinav.envs.factory import make_env
    from multinav.envs.registration import register_envs
    from multinav.run_record import load_run

    run_dir = finished_run(tmp_path_factory.mktemp("outputs"), "fig6/office-grid-shaped.yaml")  # ≈ 4 s
    grid_level = load_run(run_dir / "run.yaml").levels[-1]
    grid, value = make_env(grid_level.env, grid_level.task, "grid"), np.load(run_dir / "models/grid/value.npy")
    register_envs()
    algo = (ActivePassiveDQNConfig().environment("multinav/OfficeContinuous-v0")
            .training(potential={"from": str(run_dir), "level": "grid"}, **SMALL).build_algo())
    try:
        run = algo.trainer.runs[0]
        assert run.env.gamma == grid_level.algorithm.gamma
        env, rng, seen = gym.make("multinav/OfficeContinuous-v0"), np.random.default_rng(0), set()
        obs, _ = env.reset(seed=3)
        for _ in range(300):  # random walk through the first room: every Φ read against the table by hand
            x, y = (int(np.rint(v)) for v in obs["state"][:2])
            expected = value[grid.state_id(np.array([x, y, int(obs["automaton"])]))]
            assert run.env.potential(obs) == expected
            seen.add(float(expected))
            obs, _, terminated, truncated, _ = env.step(int(rng.integers(env.action_space.n)))
            if terminated or truncated:
                obs, _ = env.reset()
        assert len(seen) > 3  # the walk crossed cells of different value
        result = algo.train()
        assert result["env_runners"]["num_env_steps_sampled_lifetime"] == SMALL["iteration_steps"]
        learner = result["learners"]["default_policy"]
        assert math.isfinite(learner["loss_active"]) and math.isfinite(learner["loss_passive"])
        assert 0 <= result["env_runners"]["success_rate"] <= 1  # the task's acceptance
    finally:
        algo.stop()


@pytest.mark.parametrize("setting, field", [
    (lambda c: c.env_runners(num_env_runners=2), r"env_runners\.num_env_runners: 2 is not used by ActivePassiveDQN; "
                                                  r"must be 0: .* scales over seeds, one Tune trial each"),
    (lambda c: c.training(gamma=1.5), r"training\.gamma: must be in \(0, 1\]"),
    (lambda c: c.training(update_on="always"), r"training\.update_on"),
    (lambda c: c.training(potential={"from": "x", "reward": "shaped"}), r"training\.potential\.reward"),
    (lambda c: c.training(iteration_steps=0), r"training\.iteration_steps"),
])
def test_bad_settings_are_one_line_errors_naming_the_field(setting, field):
    with pytest.raises(ConfigError, match=field) as err:
        setting(cartpole()).build_algo()
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("make, message", [
    (lambda: ActivePassiveDQNConfig().build_algo(), r"environment\.env: required: a gymnasium id"),
    (lambda: cartpole().training(unknown_key=1), r"training\.unknown_key: unknown setting \(known: lr, "),
    (lambda: cartpole().training(lr="abc"), r"training\.lr: must be a number, got 'abc'"),
    # -1 is RLlib's DEPRECATED_VALUE, which its copy of a config drops: refused when set, not replaced by a default.
    (lambda: cartpole().training(lr=-1), r"training\.lr: must be > 0, got -1"),
    (lambda: cartpole().training(iteration_steps=-1), r"training\.iteration_steps: must be a positive integer"),
    (lambda: cartpole().training(potential=-1), r"training\.potential: must be a finished run's level"),
    (lambda: cartpole().debugging(seed=-1), r"debugging\.seed: must be an integer >= 0 or None \(unseeded\), got -1"),
    (lambda: ActivePassiveDQN.from_checkpoint("no/such/ckpt"), r"from_checkpoint: no/such/ckpt: no such checkpoint"),
])
def test_bad_api_input_is_one_value_error_naming_the_setting(make, message):
    with pytest.raises(ValueError, match=f"^{message}") as err:
        make()
    assert "\n" not in str(err.value)


class EpisodeCounter(RLlibCallback):
    def on_episode_end(self, **kwargs):
        pass


class ResultTagger(RLlibCallback):
    """Records on_algorithm_init and tags each result, as a user's callbacks would."""

    def on_algorithm_init(self, *, algorithm, **kwargs):
        algorithm.init_seen = True

    def on_train_result(self, *, algorithm, result, **kwargs):
        result["tagged"] = result["training_iteration"]


def test_on_algorithm_init_and_on_train_result_callbacks_are_called():
    seen = []
    algo = cartpole().callbacks(ResultTagger, on_train_result=lambda *, result, **kw: seen.append(
        result["env_runners"]["num_env_steps_sampled_lifetime"])).build_algo()
    try:
        assert algo.init_seen
        assert algo.train()["tagged"] == 1 and algo.train()["tagged"] == 2
    finally:
        algo.stop()
    assert seen == [200, 400]


@pytest.mark.parametrize("setting, message", [
    (lambda c: c.training(train_batch_size_per_learner=64), r"training\.train_batch_size_per_learner: 64 is not used "
                                                            r"by ActivePassiveDQN; use training\(train_batch_size="),
    (lambda c: c.training(minibatch_size=32), r"training\.minibatch_size: .* use training\(train_batch_size="),
    (lambda c: c.training(num_epochs=2), r"training\.num_epochs: .* use training\(updates_per_step="),
    (lambda c: c.evaluation(evaluation_interval=1), r"evaluation\.evaluation_interval: 1 is not used .* "
                                                    r"training\(greedy_episodes="),
    (lambda c: c.rl_module(model_config={"fcnet_hiddens": [32]}), r"rl_module\.model_config: .* training\(hiddens="),
    (lambda c: c.callbacks(on_episode_end=print), r"callbacks\.on_episode_end: .* only on_algorithm_init and "
                                                  r"on_train_result are called"),
    (lambda c: c.callbacks(EpisodeCounter), r"callbacks\.callbacks_class: EpisodeCounter overrides on_episode_end, "
                                            r"which ActivePassiveDQN does not call"),
    (lambda c: c.env_runners(rollout_fragment_length=8), r"env_runners\.rollout_fragment_length: 8 .* "
                                                         r"training\(rollout_fragment_length="),
    (lambda c: c.learners(num_learners=1), r"learners\.num_learners: 1 is not used .* must be 0"),
    (lambda c: c.framework("tf2"), r"framework\.framework: 'tf2' is not used"),
    (lambda c: c.environment(clip_rewards=1.0), r"environment\.clip_rewards: 1\.0 is not used"),
    (lambda c: c.multi_agent(policies={"a", "b"}), r"multi_agent\.policies: .* it is single-agent"),
    (lambda c: c.reporting(min_time_s_per_iteration=1), r"reporting\.min_time_s_per_iteration: 1 is not used"),
    (lambda c: c.debugging(log_level="INFO"), r"debugging\.log_level: 'INFO' is not used"),
])
def test_a_setting_it_does_not_use_is_refused_saying_what_to_use(setting, message):
    with pytest.raises(ConfigError, match=f"^{message}") as err:
        setting(cartpole()).validate()
    assert "\n" not in str(err.value)


def test_a_default_config_and_its_copies_are_not_refused():
    """Tune builds the algorithm from the config's dict, RLlib from its state: neither copy reads as a setting."""
    config = cartpole()
    for copy in (config, ActivePassiveDQNConfig.from_dict(config.to_dict()),
                 ActivePassiveDQNConfig.from_state(config.get_state())):
        copy.validate()


def test_every_setting_names_an_attribute_or_is_refused_by_rllib():
    """The refusal of unused settings reads the attribute each setting method's parameter sets (its name, ``_name``,
    ``callbacks_name`` or SETTING_ATTRIBUTES): a Ray upgrade that adds a setting stored elsewhere fails here. The
    others are deprecated names: RLlib refuses them, or sets their new name's attribute (which is then refused)."""
    import inspect

    from ray.rllib.algorithms.algorithm_config import AlgorithmConfig

    from multinav.rllib.algorithm import SETTING_METHODS, differs, setting_attribute

    attributes = vars(AlgorithmConfig())
    for method in SETTING_METHODS:
        for param in list(inspect.signature(getattr(AlgorithmConfig, method)).parameters)[1:]:
            if setting_attribute(param, attributes) is None:
                try:
                    changed = vars(getattr(AlgorithmConfig(), method)(**{param: 7}))
                except ValueError as err:
                    assert "deprecated" in str(err), (method, param)
                    continue
                assert any(differs(k, v, attributes[k]) for k, v in changed.items()), (method, param)


def test_rllib_dqn_names_give_the_same_run_as_the_deep_levels_names():
    """A DQNConfig().training(...) call ports by changing the class name: DQN's names, with DQN's meaning."""
    ours = dict(target_update_interval=100, learning_starts=100, buffer_size=2000, priority_alpha=0.5,
                priority_beta=0.5, prioritized_replay=True, epsilon=1.0, epsilon_end=0.05, epsilon_decay_steps=600,
                batch_size=32, adam_eps=1e-7)
    dqns = dict(target_network_update_freq=100, num_steps_sampled_before_learning_starts=100,
                replay_buffer_config={"type": "PrioritizedEpisodeReplayBuffer", "capacity": 2000, "alpha": 0.5,
                                      "beta": 0.5},
                epsilon=[(0, 1.0), (600, 0.05)], train_batch_size=32, adam_epsilon=1e-7, double_q=True, dueling=True,
                n_step=1, tau=1.0)
    results = []
    for names in (ours, dqns):
        config = (ActivePassiveDQNConfig().environment("CartPole-v1").debugging(seed=1)
                  .training(potential=upright, lr=1e-3, updates_per_step=1, iteration_steps=200, greedy_episodes=2,
                            **names))
        algo = config.build_algo()
        try:
            results.append((algo.trainer.cfg, algo.train()))
        finally:
            algo.stop()
    (cfg_ours, ours_result), (cfg_dqn, dqn_result) = results
    assert cfg_ours == cfg_dqn and cfg_dqn.target_update_interval == 100 and cfg_dqn.buffer_size == 2000
    assert dqn_result["env_runners"] == ours_result["env_runners"]
    assert dqn_result["evaluation"] == ours_result["evaluation"]
    rates = ("env_steps_per_s", "updates_per_s")  # wall clock
    assert {k: v for k, v in dqn_result["learners"]["default_policy"].items() if k not in rates} == \
        {k: v for k, v in ours_result["learners"]["default_policy"].items() if k not in rates}


def test_an_epsilon_schedule_is_rllibs_piecewise_linear_one():
    from ray.rllib.utils.schedules.piecewise_schedule import PiecewiseSchedule

    schedule = [(0, 1.0), (100, 0.5), (300, 0.1), (1000, 0.02)]
    cfg = ActivePassiveDQNConfig().training(epsilon=schedule).dqn_config()
    rllib = PiecewiseSchedule(schedule, outside_value=schedule[-1][1], framework=None)
    for t in (0, 1, 50, 99, 100, 101, 299, 300, 650, 1000, 5000):
        assert cfg.epsilon_at(t) == pytest.approx(rllib.value(t), abs=1e-12), t
    # A linear ε afterwards replaces the schedule.
    assert ActivePassiveDQNConfig().training(epsilon=schedule).training(epsilon=0.5).dqn_config().epsilon_at(0) == 0.5


def test_defaults_are_rllibs_epsilon_schedule_on_a_users_env_and_the_papers_on_this_projects():
    from ray.rllib.algorithms.dqn import DQNConfig as RLlibDQNConfig

    from multinav.rllib.algorithm import RLLIB_EPSILON
    from multinav.rllib.config import DQNConfig

    assert [tuple(p) for p in RLlibDQNConfig().epsilon] == RLLIB_EPSILON
    users = ActivePassiveDQNConfig().dqn_config(project_env=False)
    assert [users.epsilon_at(t) for t in (0, 5000, 10000, 20000)] == pytest.approx([1.0, 0.525, 0.05, 0.05])
    assert ActivePassiveDQNConfig().training(epsilon_end=0.1).dqn_config(project_env=False).epsilon_at(10000) == \
        pytest.approx(0.1)
    assert ActivePassiveDQNConfig().dqn_config(project_env=True) == DQNConfig()  # ε over total_steps, the paper's


@pytest.mark.parametrize("training, message", [
    ({"double_q": False}, r"training\.double_q: must be True, got False: it is Double DQN"),
    ({"dueling": False}, r"training\.dueling: must be True, got False: it is Dueling DQN"),
    ({"n_step": 3}, r"training\.n_step: must be 1, got 3: it learns from 1-step returns"),
    ({"tau": 0.005}, r"training\.tau: must be 1\.0, got 0\.005"),
    ({"replay_buffer_config": {"capacity": 100, "storage_unit": "episodes"}},
     r"training\.replay_buffer_config\.storage_unit: not used by ActivePassiveDQN \(known: type, capacity"),
    ({"replay_buffer_config": {"type": "MultiAgentReplayBuffer"}}, r"training\.replay_buffer_config\.type: must be one"),
    ({"epsilon": [(100, 1.0), (200, 0.1)]}, r"training\.epsilon: a schedule starts at t = 0"),
    ({"epsilon": [(0, 1.0), (200, 1.5)]}, r"training\.epsilon: every ε must be in \[0, 1\]"),
    ({"learning_starts": 10, "num_steps_sampled_before_learning_starts": 20},
     r"training\.learning_starts: given twice, under its name and under RLlib DQN's"),
])
def test_rllib_dqn_settings_it_cannot_honour_are_refused(training, message):
    with pytest.raises(ConfigError, match=f"^{message}") as err:
        ActivePassiveDQNConfig().training(**training)
    assert "\n" not in str(err.value)


def nan_when_leaning(obs) -> float:
    return math.nan if obs[2] > 0.05 else -abs(float(obs[2]))


def test_a_non_finite_potential_stops_the_iteration_naming_the_state():
    algo = cartpole(potential=nan_when_leaning).build_algo()
    try:
        with pytest.raises(ConfigError, match=r"^training\.potential: the potential is nan on the state "
                                              r"\{'state': \[[-0-9., e]+\], 'automaton': 0\}: it must be finite$"):
            algo.train()
    finally:
        algo.stop()


def test_the_shaping_wrapper_refuses_a_non_finite_potential():
    import gymnasium as gym

    from multinav.shaping import PotentialError, ShapedReward

    env = ShapedReward(gym.make("CartPole-v1"), lambda obs: math.inf if obs[0] > 0 else 0.0, gamma=0.99)
    with pytest.raises(PotentialError, match=r"^the potential is inf on the state \[[-0-9., e]+\]: it must be "):
        for seed in range(20):  # a start with x > 0 comes within a few seeds
            env.reset(seed=seed)


def test_an_env_it_cannot_train_on_is_refused_naming_the_env():
    with pytest.raises(ConfigError, match=r"^environment\.env: 'Pendulum-v1' needs a Discrete action space"):
        ActivePassiveDQNConfig().environment("Pendulum-v1").build_algo()


def test_a_box_env_is_one_block_and_the_potential_sees_its_observation():
    from multinav.rllib.algorithm import SingleBlock, StatePotential

    algo = cartpole().build_algo()
    try:
        run = algo.trainer.runs[0]
        assert isinstance(run.core_env, SingleBlock) and algo.trainer.module.qnet.n_automaton == 1
        assert isinstance(run.env.potential, StatePotential)
        obs = run.obs
        assert run.env.potential(obs) == upright(obs["state"])
    finally:
        algo.stop()


def test_tune_runs_a_grid_of_it_by_name(tmp_path):
    import ray
    from ray import tune

    ray.init(num_cpus=1, include_dashboard=False)  # an earlier Ray session: it took the name registered at import
    ray.shutdown()
    ray.init(num_cpus=2, include_dashboard=False)
    try:
        # Trials unpickle the config in their own processes: a potential importable there (not this test module).
        config = cartpole(potential=operator.itemgetter(2)).training(lr=tune.grid_search([1e-3, 5e-4]))
        results = tune.Tuner("ActivePassiveDQN", param_space=config,
                             run_config=tune.RunConfig(storage_path=str(tmp_path), stop={"training_iteration": 1},
                                                       verbose=0)).fit()
    finally:
        ray.shutdown()
    assert len(results) == 2 and not results.errors
    assert sorted(r.config["lr"] for r in results) == [5e-4, 1e-3]
    for r in results:
        assert r.metrics["env_runners"]["num_env_steps_sampled_lifetime"] == 200
        assert set(r.metrics["evaluation"]) == {"env_runners", "passive", "active"}


def test_the_private_rllib_names_used_are_as_pinned():
    """The private RLlib names multinav.rllib.learner's docstring lists, with the parameters the code passes or
    receives: a Ray upgrade that renames or reshapes one fails here rather than silently leaving a fast path."""
    import inspect

    from ray.rllib.core.learner.learner import Learner
    from ray.rllib.core.learner.torch.torch_learner import TorchLearner

    import multinav.rllib.learner as ours

    def params(fn):
        return list(inspect.signature(fn).parameters)

    assert params(TorchLearner._uncompiled_update)[:2] == ["self", "batch"]
    assert {"training_data", "num_total_minibatches", "num_epochs", "minibatch_size",
            "shuffle_batch_per_epoch"} <= set(params(Learner._create_iterator_if_necessary))
    assert params(TorchLearner._compute_off_policyness) == ["self", "batch"]
    assert params(Learner._log_steps_trained_metrics) == ["self", "batch"]
    assert "_no_metrics_reduce" in params(Learner.update)
    for name in ("_uncompiled_update", "_create_iterator_if_necessary", "_compute_off_policyness",
                 "_log_steps_trained_metrics"):
        assert name in ours.__doc__ and name in vars(ours.ActivePassiveDQNLearner), name


def test_the_private_torch_names_used_are_as_pinned(tmp_path):
    """MemberAdam calls the functions torch wraps in ``torch._disable_dynamo`` (multinav.rllib.learner's docstring):
    they still exist as ``__wrapped__``, and a learner built, trained, saved and restored never imports torch._dynamo
    (before: ≈ 3 s of every deep trial's start)."""
    import subprocess
    import sys
    from pathlib import Path

    import torch

    for name in ("add_param_group", "state_dict", "load_state_dict"):
        assert callable(getattr(torch.optim.Optimizer, name).__wrapped__), name
    code = f"""
import sys
sys.path.insert(0, {str(Path(__file__).parent)!r})
from pathlib import Path
from multinav.rllib.level import DeepLevelTrainer
from test_dqn import context, corridor_level
level = corridor_level(400, shaped=True, checkpoint_interval=400)
trainer = DeepLevelTrainer([context(level, Path({str(tmp_path)!r}))])
trainer.start()
trainer.train_until(400)
trainer.save_checkpoint(trainer.runs[0])
again = DeepLevelTrainer([context(level, Path({str(tmp_path)!r}))])
again.start()
assert again.runs[0].step == 400, again.runs[0].step
print("torch._dynamo" in sys.modules)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                         env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.split()[-1] == "False"


def test_the_private_ray_names_of_the_ray_session_are_as_pinned():
    """multinav.ray_session's docstring lists the private Ray names it relies on: ``--address auto`` is resolved by
    Ray's own ``canonicalize_bootstrap_address`` (no public function finds the cluster of the last ``ray start``),
    and a raylet that did not register is recognised by the text of Ray's startup timeout."""
    import inspect

    from ray._private import node, services

    import multinav.ray_session as ours

    assert list(inspect.signature(services.canonicalize_bootstrap_address).parameters)[:1] == ["addr"]
    assert ours.STARTUP_TIMEOUT in inspect.getsource(node)
    assert "canonicalize_bootstrap_address" in ours.__doc__ and "STARTUP_TIMEOUT" in ours.__doc__
