"""Continuous rooms MDP (level 0): dynamics against hand-computed steps (docs/reference.md §Continuous dynamics),
and its product with a task."""

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from multinav.envs.continuous_rooms import (ACCELERATE, DECELERATE, INTERACT, LEFT, NOOP, RIGHT,
                                            ContinuousRoomsEnv)

STRIP = "#####\n#aaa#\n#####"  # one free row (y = 1), x = 1..3
TWO_ROWS = "#####\n#aaa#\n#bbb#\n#####"  # free rows y = 1, 2


def make(map="office", start=(16, 6), **kw):
    env = ContinuousRoomsEnv(map=map, start=start, fail_p=kw.pop("fail_p", 0.0), **kw)
    env.reset(seed=0)
    return env


def expected_obs(x, y, theta, v):
    r = math.radians(theta)
    return np.array([x, y, math.cos(r), math.sin(r), v * math.cos(r), v * math.sin(r)], dtype=np.float32)


def test_reset_pose_and_spaces():
    env = ContinuousRoomsEnv()
    obs, info = env.reset(seed=3)
    np.testing.assert_array_equal(obs, expected_obs(16, 6, 90, 0))
    assert env.observation_space.contains(obs) and env.action_space.n == 6
    assert env.interact_action == INTERACT == 4
    assert env.cell(obs) == (16, 6) and env.room_letter(obs) == "G"


def test_turns_wrap_and_do_not_move_at_rest():
    env = make()
    obs, *_ = env.step(LEFT)
    np.testing.assert_allclose(obs, expected_obs(16, 6, 130, 0), atol=1e-7)
    for _ in range(3):
        obs, *_ = env.step(RIGHT)  # 130 → 90 → 50 → 10
    assert env.pose[2] == 10.0
    obs, *_ = env.step(RIGHT)  # 10 − 40 = −30 → 330
    assert env.pose[2] == 330.0
    for _ in range(8):
        env.step(LEFT)  # 330 + 320 = 650 → 290 (θ ≥ 360 wraps by mod 360)
    assert env.pose[2] == 290.0
    assert env.pose[:2] == (16.0, 6.0)


def test_accelerate_clips_then_coasts_with_every_action():
    env = make()
    ys = []
    for a in (ACCELERATE, ACCELERATE, ACCELERATE, ACCELERATE, NOOP, INTERACT):
        obs, r, term, trunc, info = env.step(a)
        ys.append(float(obs[1]))
        assert r == 0.0 and not term and not trunc
    # v = 0.2, 0.4, 0.6, 0.6 (clipped), then NOOP and INTERACT coast at 0.6; θ = 90° moves up (y decreases).
    np.testing.assert_allclose(ys, [5.8, 5.4, 4.8, 4.2, 3.6, 3.0], atol=1e-5)
    assert env.pose[3] == pytest.approx(0.6)
    np.testing.assert_allclose(obs[4:], [0.6 * math.cos(math.pi / 2), 0.6], atol=1e-6)
    assert env.cell(obs) == (16, 3) and env.room_letter(obs) == "y"


def test_turning_moves_along_the_new_heading():
    env = make()
    env.step(ACCELERATE)  # v = 0.2 at 90°: (16, 5.8)
    obs, *_ = env.step(LEFT)  # θ = 130°, then move 0.2 along 130°
    x = 16 + 0.2 * math.cos(math.radians(130))
    y = 5.8 - 0.2 * math.sin(math.radians(130))
    np.testing.assert_allclose(obs[:2], [x, y], atol=1e-5)


def test_decelerate_snaps_to_zero_and_stops():
    env = make()
    for _ in range(3):
        env.step(ACCELERATE)  # 0.2 + 0.2 + 0.2 = 0.6000000000000001 → clipped to 0.6
    for _ in range(3):
        obs, *_ = env.step(DECELERATE)  # 0.4, 0.2, ≈ −3e-17 → snapped to exactly 0
    assert env.pose[3] == 0.0
    before = obs.copy()
    obs, *_ = env.step(NOOP)
    np.testing.assert_array_equal(obs, before)
    env.step(DECELERATE)
    assert env.pose[3] == 0.0  # min_velocity clips


def test_wall_keeps_position_stops_and_keeps_heading():
    env = make(STRIP, (1, 1))
    obs, *_ = env.step(ACCELERATE)  # candidate y = 0.8 → cell (1, 1): free
    assert float(obs[1]) == pytest.approx(0.8)
    obs, *_ = env.step(ACCELERATE)  # v = 0.4, candidate y = 0.4 → cell (1, 0): wall
    assert float(obs[1]) == pytest.approx(0.8) and env.pose[3] == 0.0
    obs, *_ = env.step(LEFT)  # heading changes even at a wall; no motion at v = 0
    assert env.pose[2] == 130.0 and float(obs[1]) == pytest.approx(0.8)


def test_rounding_is_half_to_even():
    env = make(TWO_ROWS, (2, 1))
    assert env.cell([2.5, 1.5]) == (2, 2) and env.cell([3.5, 0.5]) == (4, 0) and env.cell([1.5, 2.5]) == (2, 2)
    # Moving down (θ = 270°) by 0.5 from y = 2: candidate 2.5 → rint 2 (free; half-up would say the wall row 3).
    env.set_pose(2.0, 2.0, 270.0, 0.5)
    obs, *_ = env.step(NOOP)
    assert float(obs[1]) == 2.5 and env.pose[3] == 0.5 and env.room_letter(obs) == "b"
    obs, *_ = env.step(NOOP)  # candidate 3.0 → wall: stay at 2.5, stop
    assert float(obs[1]) == 2.5 and env.pose[3] == 0.0
    # Upward from y = 1.0 by 0.5: candidate 0.5 → rint 0 (wall) → stop.
    env.set_pose(2.0, 1.0, 90.0, 0.5)
    obs, *_ = env.step(NOOP)
    assert float(obs[1]) == 1.0 and env.pose[3] == 0.0


def test_failures_replace_uniformly_and_are_seeded():
    env = ContinuousRoomsEnv(fail_p=0.9, time_limit=10_000)
    env.reset(seed=1)
    executed = [env.step(NOOP)[4]["executed_action"] for _ in range(3000)]
    counts = np.bincount(executed, minlength=6) / len(executed)
    # NOOP kept with 0.1 + 0.9/6 = 0.25, each other action 0.15.
    np.testing.assert_allclose(counts, [0.15, 0.15, 0.15, 0.15, 0.15, 0.25], atol=0.03)
    a, b = ContinuousRoomsEnv(fail_p=0.3), ContinuousRoomsEnv(fail_p=0.3)
    a.reset(seed=7), b.reset(seed=7)
    for i in range(100):
        np.testing.assert_array_equal(a.step(i % 6)[0], b.step(i % 6)[0])


def test_truncation_at_time_limit():
    env = make(time_limit=5)
    flags = [env.step(NOOP)[2:4] for _ in range(5)]
    assert flags == [(False, False)] * 4 + [(False, True)]


def test_check_env_and_render():
    for mode in ("ansi", "human"):
        check_env(ContinuousRoomsEnv(render_mode=mode), skip_render_check=False)
    env = make(render_mode="ansi")
    text = env.render()
    assert text.splitlines()[6][16] == "@" and "θ=90°" in text


def test_registered_ids_and_office_product():
    import multinav.envs  # noqa: F401  (registers the ids)

    env = gym.make("multinav/OfficeContinuous-v0")
    obs, info = env.reset(seed=0)
    assert set(obs) == {"state", "automaton"} and obs["automaton"] == 0
    assert env.observation_space["automaton"].n == 10
    # Driving straight up from (16, 6) crosses entrance 2 (b) into room 2 (y): before room 1 that does not count.
    for _ in range(8):
        obs, r, term, trunc, info = env.step(ACCELERATE)
    assert obs["automaton"] == 0 and r == 0.0
    assert gym.make("multinav/ContinuousRooms-v0").reset(seed=0)[0].shape == (6,)
