"""A short deep run's logs, pinned: ``train`` of three tiny experiments (plain Dueling DQN, Algorithm 1's pair
shaped from a grid level, and plain DQN on the reference's network) from a temporary working directory writes logs
equal, byte for byte, to the ones committed in ``tests/expected/deep/``. The C++ kernels give the same floats on every
x86-64 CPU (``test_kernel_portability``), so this holds on any such machine; a change that moves a single float of
training fails here. learner.csv is compared without its two timing columns (``env_steps_per_s``, ``updates_per_s``: wall
clock), every other file whole.

After a change that is meant to change training, regenerate the expected files and say why in the commit:
``python tests/test_deep_regression.py --regenerate``.
"""

import csv
import io
import os
import shutil
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import pytest
import yaml

EXPECTED = Path(__file__).parent / "expected" / "deep"
CORRIDOR = "#####\n#bbb#\n#aaa#\n#aaa#\n#aaa#\n#####"
CONTINUOUS = {"name": "continuous",
              "env": {"kind": "continuous_rooms", "map": CORRIDOR, "start": [2, 4], "fail_p": 0.05, "time_limit": 30},
              "task": {"kind": "reach", "goal": "b"},
              "algorithm": {"kind": "dqn", "total_steps": 2000, "gamma": 0.9, "learning_rate": 0.001,
                            "learning_starts": 200, "buffer_size": 5000, "updates_per_step": 1,
                            "target_update_interval": 200, "checkpoint_interval": 1000},
              "evaluation": {"interval": 500, "episodes": 3, "final_episodes": 5}}
GRID = {"name": "grid", "env": {"kind": "grid_rooms", "map": CORRIDOR, "start": [2, 4], "time_limit": 30},
        "task": {"kind": "reach", "goal": "b"},
        "algorithm": {"kind": "q_learning", "total_steps": 2000, "gamma": 0.9},
        "evaluation": {"interval": 1000, "episodes": 2}}
REFERENCE = {**CONTINUOUS, "algorithm": {**CONTINUOUS["algorithm"], "total_steps": 600, "network": "reference"},
             "evaluation": {"interval": 300, "episodes": 3, "final_episodes": 5}}
EXPERIMENTS = {"pinned-plain": [CONTINUOUS], "pinned-shaped": [GRID, {**CONTINUOUS, "shaping": {"from": "grid"}}],
               "pinned-reference": [REFERENCE]}
LOGS = ("evaluation.csv", "episodes.csv", "final.csv", "learner.csv")
TIMING = ("env_steps_per_s", "updates_per_s")


def _comparable(path: Path) -> str:
    text = path.read_text()
    if path.name != "learner.csv":
        return text
    rows = list(csv.DictReader(io.StringIO(text)))
    out = io.StringIO()
    writer = csv.DictWriter(out, [c for c in rows[0] if c not in TIMING], lineterminator="\n", extrasaction="ignore")
    writer.writeheader()
    writer.writerows(rows)
    return out.getvalue()


def _train_all(root: Path) -> None:
    from multinav.__main__ import main

    for name, levels in EXPERIMENTS.items():
        (root / f"{name}.yaml").write_text(yaml.safe_dump({"name": name, "levels": levels}, sort_keys=False))
        assert main(["train", "--params", f"{name}.yaml", "--out", "outputs"]) == 0


@pytest.mark.skipif(os.environ.get("MULTINAV_PER_STATE") == "torch", reason="pins the C++ kernels' floats")
def test_a_short_deep_run_writes_the_pinned_logs(tmp_path, monkeypatch):
    from multinav.rllib import per_state

    if per_state.library() is None:
        pytest.skip("no C++ compiler: torch's ops round differently")
    monkeypatch.chdir(tmp_path)
    _train_all(Path("."))
    for name in EXPERIMENTS:
        for log in LOGS:
            got = Path(f"outputs/{name}/seed0/logs/continuous/{log}")
            expected = EXPECTED / name / log
            assert _comparable(got) == expected.read_text(), f"{name}/{log} differs from {expected}"


if __name__ == "__main__" and sys.argv[1:] == ["--regenerate"]:
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        os.chdir(tmp)
        _train_all(Path("."))
        for name in EXPERIMENTS:
            shutil.rmtree(EXPECTED / name, ignore_errors=True)
            (EXPECTED / name).mkdir(parents=True)
            for log in LOGS:
                (EXPECTED / name / log).write_text(_comparable(Path(f"outputs/{name}/seed0/logs/continuous/{log}")))
    print(f"regenerated {EXPECTED}")
