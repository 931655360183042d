"""Every bad value is refused before anything runs: one line `error: <where>: <what>`, exit 2, nothing written.

One table, through the command line, from a temporary working directory with relative paths. Each case names the
`<where>` its error must start with and a piece of its `<what>`; the directory must hold exactly the files the case
made itself afterwards.
"""

import os
import shutil
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from multinav.__main__ import main
from multinav.config import EnvConfig, TaskConfig
from multinav.envs.factory import make_env
from multinav.ray_session import CONNECT_TIMEOUT
from multinav.tabular import q_learning
from multinav.tabular.q_learning import EPISODE_LOG_START, QLearning, QLearningConfig

ROOT = Path(__file__).resolve().parent.parent
ROOMS4 = str(ROOT / "experiments/fig2a/rooms4-q.yaml")
OFFICE = str(ROOT / "experiments/fig6/office-dqn.yaml")
BIG = 2 ** 63


def train(*argv, params=ROOMS4):
    return ["train", "--params", params, "--out", "out", *argv]


def sets(*assignments, params=ROOMS4):
    return train(*(x for a in assignments for x in ("--set", a)), params=params)


def write(name, content):
    """A file the case needs, made in the working directory before the command."""
    def make(tmp):
        path = tmp / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(content if isinstance(content, bytes) else content.encode())
    return make


def experiment_with(**fields):
    """exp.yaml: the experiment ROOMS4 with some top-level fields replaced (the seeds: --set does not place runs)."""
    def make(tmp):
        raw = yaml.safe_load(Path(ROOMS4).read_text())
        raw.update(fields)
        (tmp / "exp.yaml").write_text(yaml.safe_dump(raw, sort_keys=False))
    return make


def run_yaml_with(**changes):
    """A run.yaml as `train` writes it (seed 5), with some of its fields edited."""
    def make(tmp):
        from multinav.config import to_dict
        from multinav.experiment import load_experiment

        record = to_dict(load_experiment(ROOMS4).for_seed(5))
        record.update(changes)
        (tmp / "run.yaml").write_text(yaml.safe_dump(record, sort_keys=False))
    return make


def tune_config(**fields):
    body = {"experiment": ROOMS4, "grid": {"levels.grid.algorithm.learning_rate": [0.1, 0.5]}, "seeds": [0, 1],
            **fields}
    return write("grid.yaml", yaml.safe_dump(body))


CASES = [
    # finite numbers everywhere
    ("shaping.gamma NaN", sets("levels.grid.shaping={from: abstract}", "levels.grid.shaping.gamma=.nan",
                               params=str(ROOT / "experiments/fig2a/rooms4-shaped.yaml")),
     None, "levels.grid.shaping.gamma", "finite"),
    ("shaping.gamma -3", sets("levels.grid.shaping.gamma=-3", params=str(ROOT / "experiments/fig2a/rooms4-shaped.yaml")),
     None, "levels.grid.shaping.gamma", "(0, 1]"),
    ("shaping.gamma 2", sets("levels.grid.shaping.gamma=2", params=str(ROOT / "experiments/fig2a/rooms4-shaped.yaml")),
     None, "levels.grid.shaping.gamma", "(0, 1]"),
    ("dqn learning_rate inf", sets("levels.continuous.algorithm.learning_rate=.inf", params=OFFICE),
     None, "levels.continuous.algorithm.learning_rate", "finite"),
    ("q learning_rate_end NaN", sets("levels.grid.algorithm.learning_rate_end=.nan"),
     None, "levels.grid.algorithm.learning_rate_end", "finite"),
    ("env params NaN", sets("levels.continuous.env.params={max_velocity: .nan}", params=OFFICE),
     None, "levels.continuous.env.params.max_velocity", "finite"),
    # integers within int64 and what the machine holds
    ("total_steps beyond int64", sets(f"levels.grid.algorithm.total_steps={BIG}"),
     None, "levels.grid.algorithm.total_steps", "64 bits"),
    ("time_limit beyond int64", sets(f"levels.grid.env.time_limit={BIG}"), None, "levels.grid.env.time_limit",
     "64 bits"),
    ("epsilon_decay_steps beyond int64", sets(f"levels.grid.algorithm.epsilon_decay_steps={BIG}"),
     None, "levels.grid.algorithm.epsilon_decay_steps", "64 bits"),
    ("total_steps 1e12 on a tabular level", sets("levels.grid.algorithm.total_steps=1000000000000"),
     None, "levels.grid.evaluation.interval", "1000000001 evaluations"),
    ("buffer_size 1e12", sets("levels.continuous.algorithm.buffer_size=1000000000000", params=OFFICE),
     None, "levels.continuous.algorithm.buffer_size", "GiB of replay memory"),
    ("evaluation.episodes 1e10", sets("levels.grid.evaluation.episodes=10000000000"),
     None, "levels.grid.evaluation.episodes", "every evaluation runs them all"),
    ("--runs 1e7", train("--runs", "10000000"), None, "runs", "[1, 1000000]"),
    # seeds
    ("--seed -5", train("--seed", "-5"), None, "--seed", "[0, 2**63)"),
    ("seed -5 in the file", train(params="exp.yaml"), experiment_with(seed=-5), "seed", ">= 0"),
    ("seeds [3, 3]", train(params="exp.yaml"), experiment_with(seeds=[3, 3], seed=3, runs=2), "seeds",
     "seed 3 more than once"),
    ("seeds []", train(params="exp.yaml"), experiment_with(seeds=[]), "seeds", "at least one seed"),
    ("seeds [-1]", train(params="exp.yaml"), experiment_with(seeds=[-1], seed=-1), "seed", ">= 0"),
    ("edited seed: of a run.yaml", ["train", "--params", "run.yaml", "--out", "out"], run_yaml_with(seed=7),
     "seed", "disagree with seeds [5]"),
    ("runs: with seeds: of a run.yaml", ["train", "--params", "run.yaml", "--out", "out"], run_yaml_with(runs=3),
     "seed", "disagree with seeds [5]"),
    # plain names
    ("experiment named ..", sets("name=.."), None, "name", "plain name"),
    ("experiment named a/b", sets("name=a/b"), None, "name", "plain name"),
    ("experiment named .hidden", sets("name=.hidden"), None, "name", "plain name"),
    ("experiment name of 300 characters", sets("name=" + "x" * 300), None, "name", "at most 100"),
    ("level named a/b", sets("levels.grid.name=a/b"), None, "levels.a/b.name", "plain name"),
    ("level named a.b", sets("levels.grid.name=a.b"), None, "levels.a.b.name", "'.'"),
    # files
    ("YAML that is not UTF-8", ["train", "--params", "latin1.yaml"], write("latin1.yaml", b"name: caf\xe9\n"),
     "latin1.yaml", "not UTF-8"),
    ("map file that is not UTF-8", ["train", "--params", "custom.yaml", "--out", "out"],
     lambda tmp: (write("custom.yaml", (ROOT / "experiments/fig2a/rooms4-q.yaml").read_text().replace(
         "map: rooms4", "map: latin1-map.txt"))(tmp),
                  write("latin1-map.txt", (ROOT / "multinav/envs/maps/rooms4.txt").read_bytes().replace(
                      b"#gggg#yyyy#", b"#gggg#yyy\xe9#", 1))(tmp)),
     "levels.grid.env.map", "latin1-map.txt: not UTF-8 text (byte 0xe9 at offset 21)"),
    ("--set env.map to a file that is not UTF-8", sets("levels.grid.env.map=latin1-map.txt"),
     write("latin1-map.txt", b"####\n#\xff\xfe#\n####\n"), "levels.grid.env.map", "not UTF-8 text (byte 0xff"),
    ("tune config that is not UTF-8", ["tune", "--params", "latin1.yaml"], write("latin1.yaml", b"seeds: [\xff]\n"),
     "latin1.yaml", "not UTF-8"),
    ("--out under a regular file", ["train", "--params", ROOMS4, "--out", "file/out"], write("file", "x"),
     "--out", "is not a directory"),
    ("--out is a regular file", ["train", "--params", ROOMS4, "--out", "file"], write("file", "x"),
     "--out", "not a directory"),
    ("tune --out under a regular file", ["tune", "--params", "grid.yaml", "--out", "file/out"],
     lambda tmp: (tune_config()(tmp), write("file", "x")(tmp)), "--out", "is not a directory"),
    ("reproduce --out under a regular file", ["reproduce", "fig2a", "--out", "file/out"], write("file", "x"),
     "--out", "is not a directory"),
    ("plot --out under a regular file", ["plot", "fig2a", "--out", "file/figs"], write("file", "x"),
     "--out", "is not a directory"),
    ("reproduce --seed -1", ["reproduce", "fig2a", "--seed", "-1"], None, "--seed", "must be in [0, 2**63)"),
    ("plot --seed 2**63", ["plot", "fig2a", "--seed", str(2**63)], None, "--seed", "must be in [0, 2**63)"),
    ("unreachable --address", train("--address", "127.0.0.1:1"), None, "--address", "no Ray cluster reachable"),
    ("test --load x.npy --level continuous", ["test", "--params", OFFICE, "--load", "x.npy", "--level", "continuous"],
     lambda tmp: np.save(tmp / "x.npy", np.zeros((3, 6))), "--load", "is a deep level"),
    ("bench tabular --steps -5", ["bench", "tabular", "--steps", "-5"], None, "--steps", "must be in [1,"),
    ("bench dqn --replay without checkpoints", ["bench", "dqn", "--replay", "runs"],
     lambda tmp: (tmp / "runs/seed0").mkdir(parents=True), "--replay", "no intact checkpoint"),
    ("bench tabular --replay", ["bench", "tabular", "--replay", "runs"], None, "--replay", "only bench dqn"),
    ("bench tabular --network", ["bench", "tabular", "--network", "paper"], None, "--network", "only bench dqn"),
    ("bench dqn --network bogus", ["bench", "dqn", "--network", "bogus"], None, "multinav bench",
     "argument --network: invalid choice: 'bogus'"),
    ("analyze episodes --window 0", ["analyze", "episodes", ".", "--window", "0"], None, "--window", "must be > 0"),
    ("analyze episodes of a non-run", ["analyze", "episodes", "."], None, ".", "not a run directory"),
    ("test --episodes 1e10", ["test", "--params", ROOMS4, "--load", "x.npy", "--episodes", "10000000000"],
     None, "--episodes", "must be in [1, 100000]"),
    # tune configs
    ("tune seeds [3, 3]", ["tune", "--params", "grid.yaml"], tune_config(seeds=[3, 3]), "seeds", "more than once"),
    ("tune seeds []", ["tune", "--params", "grid.yaml"], tune_config(seeds=[]), "seeds", "at least one seed"),
    ("tune grid value NaN", ["tune", "--params", "grid.yaml"],
     tune_config(grid={"levels.grid.algorithm.learning_rate": [float("nan")]}),
     "grid.levels.grid.algorithm.learning_rate[0]", "finite"),
    ("tune --set of a swept key", ["tune", "--params", "grid.yaml", "--set", "levels.grid.algorithm.learning_rate=1"],
     tune_config(), "--set levels.grid.algorithm.learning_rate", "swept by the grid"),
    ("tune --set seeds", ["tune", "--params", "grid.yaml", "--set", "seeds=[1]"], tune_config(),
     "--set seeds", "set by the tune config"),
    ("tune grid over seed", ["tune", "--params", "grid.yaml"], tune_config(grid={"seed": [0, 1]}),
     "grid.seed", "set by the tune config"),
    ("empty --address", ["train", "--address", "", "--out", "out"], None, "--address", "expected host:port"),
    # one kind of config given for the other: said as such, not as an unknown key or a missing list of levels
    ("tune of an experiment", ["tune", "--params", ROOMS4], None, ROOMS4, "is an experiment config"),
    ("train of a tune config", ["train", "--params", "grid.yaml", "--out", "out"], tune_config(), "grid.yaml",
     "is a tune config"),
]


@pytest.mark.parametrize("argv, setup, where, what", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_value_is_one_line_exit_2_nothing_written(tmp_path, monkeypatch, capsys, argv, setup, where, what):
    monkeypatch.chdir(tmp_path)
    if setup is not None:
        setup(tmp_path)
    before = sorted(tmp_path.rglob("*"))
    code = main(list(argv))
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.startswith(f"error: {where}: ") and what in err, err
    assert err.count("\n") == 1, err
    assert sorted(tmp_path.rglob("*")) == before


def _listener(answer: bytes | None, backlog_full: bool = False):
    """A local TCP port that is no Ray cluster: it answers ``answer`` to every connection and closes it, or
    (None) accepts and stays silent; with ``backlog_full``, it accepts nothing (its one-slot backlog is taken), so a
    connection attempt gets no answer at all."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(0)
    held = [socket.create_connection(server.getsockname())] if backlog_full else []

    def serve():
        while True:
            conn, _ = server.accept()
            held.append(conn)
            if answer is not None:
                conn.sendall(answer)
                conn.close()

    if not backlog_full:
        threading.Thread(target=serve, daemon=True).start()
    return server, held


@pytest.mark.parametrize("kind, what", [
    ("nothing listens", f"within {CONNECT_TIMEOUT:g} s (Connection refused)"),
    ("no answer to the connection", f"within {CONNECT_TIMEOUT:g} s (no answer)"),
    ("silent after accepting", f"within {CONNECT_TIMEOUT:g} s (no answer)"),
    ("a web server", "answers, but not as a Ray cluster"),
])
def test_an_address_without_a_ray_cluster_is_one_line_within_the_timeout(tmp_path, kind, what):
    """Before anything is written, within CONNECT_TIMEOUT after the command's start-up; ray.init itself would retry
    for minutes on each of these."""
    server, held = {"nothing listens": lambda: (None, []),
                    "no answer to the connection": lambda: _listener(None, backlog_full=True),
                    "silent after accepting": lambda: _listener(None),
                    "a web server": lambda: _listener(b"HTTP/1.1 400 Bad Request\r\n\r\n")}[kind]()
    address = "127.0.0.1:1" if server is None else "127.0.0.1:%d" % server.getsockname()[1]
    start = time.monotonic()
    result = subprocess.run([sys.executable, "-m", "multinav", "train", "--params", ROOMS4, "--out", "out",
                             "--address", address], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    elapsed = time.monotonic() - start
    for sock in [*held, *([server] if server else [])]:
        sock.close()
    assert result.returncode == 2, result.stderr[-2000:]
    assert result.stderr.startswith("error: --address: ") and what in result.stderr, result.stderr
    assert result.stderr.count("\n") == 1 and list(tmp_path.iterdir()) == []
    assert elapsed < CONNECT_TIMEOUT + 30  # the interpreter's start-up on a loaded machine, and the timeout


@pytest.fixture
def tmpfs(tmp_path):
    """A small tmpfs mounted at tmp/mnt with the given options (root only: skipped where mount is refused)."""
    mounts = []

    def mount(options: str) -> Path:
        point = tmp_path / f"mnt{len(mounts)}"
        point.mkdir()
        if shutil.which("mount") is None or subprocess.run(
                ["mount", "-t", "tmpfs", "-o", options, "none", str(point)], capture_output=True).returncode != 0:
            pytest.skip("cannot mount a tmpfs here")
        mounts.append(point)
        return point

    yield mount
    for point in mounts:
        subprocess.run(["umount", str(point)], check=True)


def test_read_only_and_full_disks_are_one_line(tmp_path, monkeypatch, capsys, tmpfs):
    monkeypatch.chdir(tmp_path)
    read_only = tmpfs("ro,size=64k")
    full = tmpfs("size=64k")
    fd = os.open(full / "filler", os.O_WRONLY | os.O_CREAT)
    try:  # fill it to the last block
        while os.write(fd, b"\0" * 4096):
            pass
    except OSError:
        pass
    finally:
        os.close(fd)
    for out, what in ((read_only / "out", "read-only file system"), (full / "out", "no space left")):
        assert main(["train", "--params", ROOMS4, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: --out: ") and what in err and err.count("\n") == 1, err
        assert not out.exists()


def test_tabular_memory_does_not_grow_with_total_steps(monkeypatch):
    """The training-episode log starts small and grows with the episodes run: total_steps 1e12 allocates no more
    than any other budget, and growing it on the way (here from 16 rows) changes no result."""
    env = make_env(EnvConfig(kind="grid_rooms", map="rooms4", start=[1, 9], fail_p=0.04, time_limit=50),
                   TaskConfig(kind="reach", goal="y"))

    def learner(total_steps, seed=0):
        cfg = QLearningConfig(total_steps=total_steps, gamma=0.98, epsilon_decay_steps=20000)
        return QLearning(cfg, env.model, None, 0.98, False, np.random.default_rng(seed))

    huge = learner(10 ** 12)
    assert all(len(values) == EPISODE_LOG_START for values in huge.log.values())
    whole = learner(10 ** 12)
    whole.train(60000)
    monkeypatch.setattr(q_learning, "EPISODE_LOG_START", 16)
    a, b = learner(10 ** 12), learner(10 ** 12)
    a.train(60000)  # one call: the log grows inside it, many times
    for _ in range(60):
        b.train(1000)
    episodes = a.episodes()
    assert len(episodes["length"]) > 1000 and len(a.log["length"]) < 2 * len(episodes["length"])
    assert np.array_equal(a.q_active, whole.q_active)
    for name, values in whole.episodes().items():
        assert np.array_equal(values, episodes[name])
    assert np.array_equal(a.q_active, b.q_active)
    for name, values in episodes.items():
        assert np.array_equal(values, b.episodes()[name])
