"""bench dqn on a run's replay (``--replay``): which checkpoints it takes, and that it trains on exactly their rows;
the floor trains every member of either network, with the kernels and on torch's ops; the output's tables, per
network (a tiny budget: no timing is checked); the projection of Fig. 6 schedules the trials
``reproduce fig6`` queues, in its order."""

import os
import re
import subprocess
import sys

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import pytest
import torch

from multinav.config import ConfigError
from multinav.rllib import bench

torch.set_num_threads(1)


@pytest.fixture(autouse=True, scope="module")
def no_ray_left_running():
    yield
    import ray

    if ray.is_initialized():  # the bench never starts Ray; shut down anything a failing test may have left
        ray.shutdown()


def test_each_seed_trains_on_the_replay_of_the_newest_checkpoint_of_a_run(tmp_path):
    source = bench._trainer(True, 1, tmp_path / "run")  # 1040 steps in its replay
    run = source.runs[0]
    source.train_until(1200)
    source.save_checkpoint(run)
    source.train_until(1300)
    newest = source.save_checkpoint(run)
    assert bench.replay_checkpoints(tmp_path / "run") == [newest]

    target = bench._trainer(True, 2, tmp_path / "bench")
    assert [r.replay.size for r in target.runs] == [1040, 1040]
    bench.load_replays(target, bench.read_replays([newest]))
    for copy in target.runs:  # both seeds: seed i takes checkpoint i mod 1
        assert copy.replay.size == 1300 and copy.replay.next_index == run.replay.next_index
        for name, column in run.replay.data.items():
            np.testing.assert_array_equal(copy.replay.data[name][:1300], column[:1300])
        np.testing.assert_array_equal(copy.replay.sum_tree, run.replay.sum_tree)
        np.testing.assert_array_equal(copy.replay.min_tree, run.replay.min_tree)


def test_a_directory_without_an_intact_checkpoint_is_refused_naming_the_flag(tmp_path):
    (tmp_path / "seed0/models/continuous/checkpoint_000001000").mkdir(parents=True)  # no meta.json: incomplete
    with pytest.raises(ConfigError) as err:
        bench.replay_checkpoints(tmp_path)
    assert err.value.where == "--replay" and "no intact checkpoint" in err.value.what


@pytest.mark.parametrize("network", bench.NETWORKS)
@pytest.mark.parametrize("kernels", [True, False])
def test_the_floor_steps_every_member(tmp_path, monkeypatch, kernels, network):
    from multinav.rllib import per_state

    trainer = bench._trainer(True, 2, tmp_path, network)
    if not kernels:
        monkeypatch.setattr(per_state, "_library", None)
    elif per_state.library() is None:
        pytest.skip("no C++ compiler")
    floor = bench.Floor(trainer, minibatches=16)
    assert (floor.whole is None) == (not kernels)
    params = floor.kernel_params if kernels else floor.params
    before = [p.detach().clone() for p in params]
    floor.update(bench.CALL + 3)  # a whole call and a part of one
    assert floor.updates == bench.CALL + 3
    for b, p in zip(before, params):
        moved = (p.detach() - b).reshape(floor.m, -1).abs().amax(dim=1)
        assert bool((moved > 0).all()), "every member's every parameter moves (dense Adam)"


def test_bench_dqn_prints_each_network_its_floor_and_the_loop_at_the_references_ratio():
    # A tiny budget (4 env steps a round at the paper's ratio, 400 at the reference's): the output's shape only.
    done = subprocess.run([sys.executable, "-m", "multinav", "bench", "dqn", "--network", "reference", "--steps", "8"],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    lines = done.stdout.splitlines()
    assert "network reference," in lines[0] and not any(line.startswith("paper") for line in lines)
    member = lines.index("network     ours ms  floor ms  share of the floor  (median of 5 rounds, their range; from "
                         "the totals)")
    assert re.fullmatch(r"reference +\d+\.\d{3} +\d+\.\d{3} +\d+%  \(\d+-\d+%; \d+%\)", lines[member + 1])
    loop = [i for i, line in enumerate(lines) if line.startswith("the whole loop at the reference's ratio")][0]
    assert lines[loop + 1].split() == ["network", "env", "steps/s", "SGD-only", "floor", "share", "overhead/step",
                                       "SGD/env", "step", "700k-step", "run"]
    assert re.fullmatch(r"reference +\d+ +\d+ +\d+% +-?\d+\.\d µs +\d\.\d{3} +\d+\.\d min", lines[loop + 2])
    assert lines[loop + 2:] == lines[-1:]


def test_the_projection_of_fig6_schedules_the_trials_reproduce_queues():
    # experiments/fig6 as committed: batch_seeds 3, the two arms' trials interleaved (runs.group_runs).
    assert bench.fig6_trials() == [(True, 3, 700_000), (False, 3, 840_000), (True, 2, 700_000), (False, 2, 840_000)]
    assert bench.fig6_trials(5) == [(True, 5, 700_000), (False, 5, 840_000)]
    assert bench.fig6_trials(1) == [(True, 1, 700_000), (False, 1, 840_000)] * 5
    rates = {(True, 3): 100.0, (True, 2): 140.0, (False, 3): 150.0, (False, 2): 180.0}
    # 7000 s and 5600 s side by side; shaped's 2 seeds (5000 s) on the core free at 5600 s, plain's 2 (4667 s) at
    # 7000 s: the last ends at 11667 s.
    assert bench._fig6_hours(rates, bench.fig6_trials()) == pytest.approx((7000 + 840_000 / 180) / 3600)
    # In queue order, not longest first: two short trials then a long one end at 400 s (longest first: 300 s).
    assert bench._fig6_hours({(True, 1): 1.0}, [(True, 1, 100), (True, 1, 100), (True, 1, 300)]) == 400 / 3600
