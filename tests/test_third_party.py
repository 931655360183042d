"""The envs elsewhere: gymnasium conventions (registration on import, ``module:id``, ``rgb_array``, render-mode
errors), SB3 learners on the registered ids, and a stock RLlib algorithm (new API stack) on the Ray-registered ids."""

import math
import os
import re
import subprocess
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import gymnasium as gym
import numpy as np
import pytest
import torch
from conftest import finished_run

import multinav
from multinav.envs import rendering
from multinav.envs.registration import registered_envs
from multinav.shaping import ShapedReward, find_wrapper, product_of
from multinav.tabular.value_iteration import exact_episode, greedy_policy, value_iteration

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parent.parent
LEVELS = [e.id for e in registered_envs() if e.task is not None]


@pytest.fixture(scope="module")
def rooms4_run(tmp_path_factory):
    """A finished rooms4 run: the abstract level of Fig. 2a (its V̂* shapes the grid) and a token grid level."""
    return finished_run(tmp_path_factory.mktemp("outputs"), "fig2a/rooms4-shaped.yaml",
                        "levels.grid.algorithm.total_steps=1000")


def exact_length_of(model, env) -> tuple[float, float]:
    """Exact expected episode length of an SB3 model's greedy policy on a tabular level, and the optimum's."""
    product = product_of(env)
    table = product.model
    policy, _ = model.predict(np.stack([product.observation(s) for s in range(table.n_states)]), deterministic=True)
    _, q_star = value_iteration(table, 0.98)
    return exact_episode(table, policy, 0.98)[0], exact_episode(table, greedy_policy(q_star), 0.98)[0]


# ====================================================================================================== gymnasium
def test_import_multinav_registers_the_ids_and_the_module_form_imports_it(tmp_path):
    code = ("import gymnasium as gym\n"
            "env = gym.make('multinav:multinav/Rooms8Grid-v0')\n"  # imports multinav, then makes the id
            "print(sorted(i for i in gym.registry if i.startswith('multinav/')) == sorted(%r))\n"
            "print(env.reset(seed=0)[0].tolist())\n") % [e.id for e in registered_envs()]
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, check=True)
    assert out.stdout.split("\n")[:2] == ["True", "[2, 3, 0]"]


@pytest.mark.parametrize("env_id", LEVELS)
def test_rgb_array_draws_the_map_and_the_agent(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    product = product_of(env)
    rooms_map, inner = product.rooms_map, product.env.unwrapped
    image = env.render()
    assert image.dtype == np.uint8 and image.shape == (rooms_map.height * rendering.TILE,
                                                       rooms_map.width * rendering.TILE, 3)
    t = rendering.TILE
    wall = next((x, y) for y, row in enumerate(rooms_map.rows) for x, ch in enumerate(row) if ch == "#")
    assert tuple(image[wall[1] * t + t // 2, wall[0] * t + t // 2]) == rendering.WALL
    if hasattr(inner, "pose"):  # continuous: the disc at the position, the heading segment beyond it (θ = 90°: up)
        x, y, theta, _ = inner.pose
        px, py = round((x + 0.5) * t), round((y + 0.5) * t)
        assert theta == 90.0 and not image[py, px].any()
        assert not image[py - round(0.6 * t), px].any() and image[py + round(0.6 * t), px].any()
        inner.set_pose(x, y, 0.0, 0.0)  # heading east: the segment turns with it
        image = env.render()
        assert not image[py, px + round(0.6 * t)].any() and image[py - round(0.6 * t), px].any()
    else:
        cells = [c for c in rooms_map.free_cells if rooms_map.letter(c) == product.room_letter(obs)]
        black = {(x, y) for x, y in cells if not image[y * t + t // 2, x * t + t // 2].any()}
        assert len(black) == 1  # one disc, in the agent's room (on its cell for the grid)
        if isinstance(inner.observation_space, gym.spaces.MultiDiscrete):
            assert black == {tuple(inner.start)}


@pytest.mark.parametrize("env_id", ["multinav/Rooms8Grid-v0", "multinav/OfficeContinuous-v0",
                                    "multinav/GridRooms-v0"])
def test_an_unknown_render_mode_is_a_value_error_naming_the_argument(env_id):
    with pytest.raises(ValueError, match=r"^render_mode must be one of \[.*'rgb_array'.*\], got 'video'$"):
        gym.make(env_id, render_mode="video")


# ====================================================================================================== SB3
def test_sb3_checks_every_level_and_records_rgb_frames():
    from stable_baselines3.common.env_checker import check_env
    from stable_baselines3.common.env_util import make_vec_env

    for env_id in LEVELS:
        check_env(gym.make(env_id), warn=False)
    vec = make_vec_env("multinav/OfficeContinuous-v0", n_envs=2, env_kwargs={"render_mode": "rgb_array"}, seed=0)
    vec.reset()
    frame = vec.render()
    assert frame.shape == (2 * 11 * rendering.TILE, 21 * rendering.TILE, 3)  # SB3 tiles the two envs in a column


def test_sb3_dqn_learns_the_shaped_4_rooms_grid_in_4000_steps(rooms4_run):
    """SB3 DQN, a few thousand steps, on the registered grid shaped by a finished run's abstract level: its greedy
    policy's exact expected length (on the env's known model) is within 1% of the optimum."""
    from stable_baselines3 import DQN

    env = gym.make("multinav/Rooms4Grid-v0", shaping={"from": str(rooms4_run), "level": "abstract"})
    model = DQN("MlpPolicy", env, learning_rate=1e-3, learning_starts=500, batch_size=64, gamma=0.98, train_freq=1,
                target_update_interval=100, exploration_fraction=0.5, exploration_final_eps=0.05, seed=1)
    model.learn(4000)
    length, optimal = exact_length_of(model, env)
    assert optimal == pytest.approx(11.48, abs=0.01) and length <= 1.01 * optimal


def test_sb3_multi_input_policy_on_the_continuous_office():
    """The Dict observation (pose Box, automaton Discrete) goes to SB3's MultiInputPolicy unchanged: the automaton
    is one-hot encoded beside the 6 pose features, and a short PPO run updates the policy."""
    from stable_baselines3 import PPO

    env = gym.make("multinav/OfficeContinuous-v0")
    model = PPO("MultiInputPolicy", env, n_steps=128, batch_size=64, n_epochs=1, seed=0)
    assert model.policy.features_extractor.features_dim == 6 + 10
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(128)
    assert model.num_timesteps == 128
    assert any(not torch.equal(a, b) for a, b in zip(before, model.policy.parameters()))


# ====================================================================================================== RLlib
def ppo_config(env_id: str, env_config: dict, batch: int):
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.connectors.env_to_module import FlattenObservations

    return (PPOConfig()
            .environment(env_id, env_config=env_config)
            .env_runners(num_env_runners=0, rollout_fragment_length=batch,
                         env_to_module_connector=lambda env, spaces, device: FlattenObservations())
            .training(train_batch_size_per_learner=batch, minibatch_size=batch // 2, num_epochs=1)
            .debugging(seed=0))


def local_env(algo) -> gym.Env:
    return algo.env_runner_group.local_env_runner.env.unwrapped.envs[0]


def test_rllib_ppo_iteration_on_the_continuous_office(ray_local):
    multinav.register_envs()  # with Ray's registry too
    algo = ppo_config("multinav/OfficeContinuous-v0", {}, 200).build_algo()
    try:
        result = algo.train()
        module = algo.get_module()
        assert result["env_runners"]["num_env_steps_sampled"] == 200
        assert module.observation_space.shape == (6 + 10,)  # FlattenObservations: pose + one-hot automaton
        assert isinstance(product_of(local_env(algo)).env.unwrapped, type(gym.make(
            "multinav/OfficeContinuous-v0").unwrapped))
    finally:
        algo.stop()


def test_rllib_ppo_iteration_on_a_shaped_registered_grid(ray_local, rooms4_run):
    """env_config carries the shaping section: the runner's env is the shaped level, and the episode returns RLlib
    reports are the shaped ones (true return + Σ F), which are not whole numbers."""
    multinav.register_envs()
    env_config = {"shaping": {"from": str(rooms4_run), "level": "abstract"}}
    algo = ppo_config("multinav/Rooms4Grid-v0", env_config, 400).build_algo()
    try:
        result = algo.train()
        env = find_wrapper(local_env(algo), ShapedReward)
        assert env.reward == "shaped" and env.gamma == 0.98
        assert result["env_runners"]["num_env_steps_sampled"] == 400
        episode_return = result["env_runners"]["episode_return_mean"]
        assert math.isfinite(episode_return) and episode_return != round(episode_return)
    finally:
        algo.stop()


# ====================================================================================================== README
#: The README's budgets, made small here; each pattern must occur in the README's examples.
SMALL = [(r"\.learn\([\d_]+\)", ".learn(300)"), (r"num_env_runners=1", "num_env_runners=0"),
         (r"train_batch_size_per_learner=\d+", "train_batch_size_per_learner=200"),
         (r"minibatch_size=\d+", "minibatch_size=100")]
README_RUN = "outputs/rooms8-shaped/seed0"


def readme_examples(*sections: str) -> list[str]:
    text = (ROOT / "README.md").read_text()
    blocks = []
    for title in sections:
        body = text.split(f"\n## {title}\n", 1)[1].split("\n## ", 1)[0]
        blocks += re.findall(r"```python\n(.*?)```", body, re.S)
    return blocks


def test_readme_examples_run(ray_local, rooms8_run):
    """The Python of "Use the envs elsewhere" and "Shaping any learner", run as written but for smaller budgets
    and the run directory (a finished rooms8 run)."""
    blocks = readme_examples("Use the envs elsewhere", "Shaping any learner")
    assert len(blocks) == 5
    source = "\n".join(blocks)
    for pattern, _ in SMALL:
        assert re.search(pattern, source), pattern
    assert README_RUN in source
    spaces = []
    for block in blocks:
        for pattern, replacement in SMALL:
            block = re.sub(pattern, replacement, block)
        namespace: dict = {}
        exec(compile(block.replace(README_RUN, str(rooms8_run)), "README.md", "exec"), namespace)
        spaces.append(namespace)
    assert spaces[0]["frame"].shape == (176, 336, 3) and spaces[0]["frame"].dtype == np.uint8
    shaped = find_wrapper(spaces[2]["env"], ShapedReward)
    assert shaped.reward == "shaped" and shaped.gamma == 0.98
    last = spaces[4]
    assert last["info"]["potential"] == last["phi"].on(last["env"])(last["obs"]) > 0


def test_readme_ray_snippet_as_written_logs_no_error_line(tmp_path):
    """The README's PPO on a registered id, with its remote env runner (num_env_runners=1, as written; the test
    above runs it without one), from a temporary working directory: it printed Ray's `E ... core_worker.cc:2478:
    Actor with class name: 'SingleAgentEnvRunner' ... has constructor arguments in the object store and
    max_restarts > 0` line, which `.fault_tolerance(restart_failed_env_runners=False)` (max_restarts 0) avoids."""
    (block,) = [b for b in readme_examples("Use the envs elsewhere") if "PPOConfig" in b]
    for pattern, replacement in SMALL[2:]:  # a smaller batch; the env runner as written
        block = re.sub(pattern, replacement, block)
    done = subprocess.run([sys.executable, "-c", block], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.split()[-1] == "200"  # num_env_steps_sampled
    errors = [line for line in done.stderr.splitlines() if re.search(r"^\[[\d :,.-]+ E \d+ \d+\]|core_worker", line)]
    assert errors == []
