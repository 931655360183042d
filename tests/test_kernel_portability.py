"""The C++ kernels give the same floats on every x86-64 instruction set: a short deep run (both members, shaped, a few dozen SGD steps)
of each network (the paper's, the reference's) trained with the library built for the baseline x86-64, for
x86-64-v3 (AVX2, FMA available) and, where this CPU has it, x86-64-v4 (AVX-512), ends with bit-identical weights,
Adam moments and evaluation. This is what makes a deep run a
function of its seed on any x86-64 machine; a test pinned to one CPU's floats could not show it."""

import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest

from multinav.rllib import per_state

TESTS = Path(__file__).parent

# A few hundred env steps of the corridor level of test_dqn (shaped: two members, SGD from step 200) on each network,
# then a digest of every tensor of the module and the optimiser and of a greedy evaluation.
RUN = """
import hashlib, sys, torch
sys.path.insert(0, {tests!r})
from pathlib import Path
from multinav.rllib import level as deep, per_state
from test_batched_seeds import member_state
from test_dqn import context, corridor_level
assert per_state.library() is not None
digest = hashlib.sha256()
for network in ("paper", "reference"):
    level = corridor_level(600, shaped=True, eval_interval=300, network=network)
    trainer = deep.DeepLevelTrainer([context(level, Path({tmp!r}) / network)])
    assert trainer.learner._whole_step_for_update() is not None
    trainer.train_until(600)
    for name, t in sorted(member_state(trainer, 0).items()):
        digest.update(name.encode() + t.detach().contiguous().numpy().tobytes())
    digest.update(repr(sorted(trainer.evaluate(trainer.runs[0]).items())).encode())
print(per_state.target(), digest.hexdigest())
"""


def _cpu_flags() -> set[str]:
    try:
        line = next(x for x in Path("/proc/cpuinfo").read_text().splitlines() if x.startswith("flags"))
    except (OSError, StopIteration):
        return set()
    return set(line.split(":", 1)[1].split())


def _targets() -> list[str]:
    flags = _cpu_flags()
    targets = ["x86-64"]
    for name, needs in per_state._X86_LEVELS[1:]:
        if needs <= flags:
            targets.append(name)
    return targets


@pytest.mark.skipif(platform.machine() != "x86_64" or per_state.library() is None,
                    reason="x86-64 with a C++ compiler")
def test_a_deep_run_has_the_same_floats_on_every_x86_64_level(tmp_path):
    targets = _targets()
    assert len(targets) >= 2, "this CPU offers only the baseline level: nothing to compare"
    digests = {}
    for target in targets:
        env = {**os.environ, "MULTINAV_KERNEL_TARGET": target, "MULTINAV_CACHE": str(tmp_path / "cache"),
               "OMP_NUM_THREADS": "1"}
        out = subprocess.run([sys.executable, "-c", RUN.format(tests=str(TESTS), tmp=str(tmp_path / target))],
                             env=env, capture_output=True, text=True, timeout=600)
        assert out.returncode == 0, out.stderr[-2000:]
        built, digest = out.stdout.split()[-2:]
        assert built == target
        digests[target] = digest
    # One library per target was built (the cache is keyed by the flags), and all give the same floats.
    assert len(list((tmp_path / "cache").glob("per_state-*.so"))) == len(targets)
    assert len(set(digests.values())) == 1, digests


def test_the_build_names_a_level_not_native(monkeypatch):
    monkeypatch.delenv("MULTINAV_KERNEL_TARGET", raising=False)
    flags = per_state.build_flags()
    assert "-ffp-contract=off" in flags
    assert "-march=native" not in flags or platform.machine() != "x86_64"
    monkeypatch.setenv("MULTINAV_KERNEL_TARGET", "x86-64")
    assert "-march=x86-64" in per_state.build_flags() and "-mtune=generic" in per_state.build_flags()
    record = per_state.kernel_build()
    assert record["implementation"] in ("c++", "torch")
    if record["implementation"] == "c++":
        assert record["flags"] == per_state.build_flags() and record["compiler_version"]
