"""Grid search: tune configs, points named by their values, ranking of grid points on their exact evaluations,
bad input, and Tune's files as a Tune user reads them."""

import json
import math
from pathlib import Path

import pytest
import yaml

from multinav.__main__ import main
from multinav.config import ConfigError
from multinav.evaluation import EvaluationLog, TABULAR_COLUMNS
from multinav.tuning import TuneConfig, load_tune, rank

ROOT = Path(__file__).resolve().parent.parent


def write_tune(tmp_path, **fields) -> str:
    body = {"experiment": str(ROOT / "experiments/fig2a/rooms4-q.yaml"), "out": str(tmp_path / "out"),
            "grid": {"levels.grid.algorithm.learning_rate": [0.1, 0.5]}, "seeds": [0, 1], **fields}
    path = tmp_path / "grid.yaml"
    path.write_text(yaml.safe_dump(body, sort_keys=False))
    return str(path)


@pytest.mark.parametrize("path", sorted((ROOT / "tune_configs").glob("*.yaml")), ids=lambda p: p.name)
def test_shipped_tune_configs_load(path, tmp_path, monkeypatch):
    name, cfg, points = load_tune(str(path))
    assert len(points) == math.prod(len(v) for v in cfg.grid.values())
    assert len({exp.name for _, exp in points}) == len(points)
    monkeypatch.chdir(tmp_path)  # elsewhere: their experiment (relative to the repository) is found there
    elsewhere = [(exp.name, exp.levels, exp.run_seeds) for _, exp in load_tune(str(path))[2]]  # out: from here
    assert elsewhere == [(exp.name, exp.levels, exp.run_seeds) for _, exp in points]


def test_a_tune_configs_missing_experiment_names_the_key(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError) as err:
        load_tune(write_tune(tmp_path, experiment="experiments/none.yaml"))
    assert err.value.where == f"{tmp_path / 'grid.yaml'}: experiment"
    assert err.value.what.startswith("experiments/none.yaml: no such file (a relative path is read from the working")


def test_grid_points_carry_their_values(tmp_path):
    _, _, points = load_tune(write_tune(tmp_path, grid={"levels.grid.algorithm.learning_rate": [0.1, 0.5],
                                                        "levels.grid.algorithm.epsilon_end": [0.0, 0.2]}))
    values = [(exp.levels[0].algorithm.learning_rate, exp.levels[0].algorithm.epsilon_end) for _, exp in points]
    assert values == [(0.1, 0.0), (0.1, 0.2), (0.5, 0.0), (0.5, 0.2)]
    assert all(exp.run_seeds == [0, 1] for _, exp in points)


def test_grid_points_are_named_by_their_values(tmp_path):
    grid = {"levels.grid.algorithm.learning_rate": [0.1, 0.5], "levels.abstract.algorithm.epsilon": [1.0],
            "levels.grid.algorithm.epsilon": [0.5]}
    body = {"experiment": str(ROOT / "experiments/fig2a/rooms4-shaped.yaml"), "grid": grid, "seeds": [0]}
    path = tmp_path / "grid.yaml"
    path.write_text(yaml.safe_dump(body, sort_keys=False))
    names = [exp.name for _, exp in load_tune(str(path))[2]]
    # Keys shortened to their shortest unique suffix: the two epsilons keep their level.
    assert names == ["grid-learning_rate=0.1,abstract.algorithm.epsilon=1.0,grid.algorithm.epsilon=0.5",
                     "grid-learning_rate=0.5,abstract.algorithm.epsilon=1.0,grid.algorithm.epsilon=0.5"]
    # A value inserted into the grid renames no other point (position-named points were all shifted).
    grid["levels.grid.algorithm.learning_rate"] = [0.05, 0.1, 0.5]
    path.write_text(yaml.safe_dump(body, sort_keys=False))
    assert [exp.name for _, exp in load_tune(str(path))[2]][1:] == names
    # A value that cannot be part of a directory name: the point is named by a hash of its values.
    map_path = tmp_path / "maps" / "rooms4.txt"
    map_path.parent.mkdir()
    map_path.write_text((ROOT / "multinav/envs/maps/rooms4.txt").read_text())
    body["grid"] = {"levels.grid.env.map": [str(map_path), "rooms4"], "levels.abstract.env.map": ["rooms4"]}
    path.write_text(yaml.safe_dump(body, sort_keys=False))
    hashed, plain = [exp.name for _, exp in load_tune(str(path))[2]]
    assert plain == "grid-grid.env.map=rooms4,abstract.env.map=rooms4"
    assert hashed.startswith("grid-") and len(hashed) == len("grid-") + 12 and "/" not in hashed


def _fake_runs(exp, hits: list[int | None], steps=(0, 1000, 2000, 3000)):
    """evaluation.csv per seed, within 5% of the optimum 10 from the given step on (None: never)."""
    for seed, hit in zip(exp.run_seeds, hits):
        log = EvaluationLog(exp.run_dir(seed) / "logs/grid/evaluation.csv", TABULAR_COLUMNS)
        for step in steps:
            exact = 10.0 if hit is not None and step >= hit else 20.0
            log.append({"step": step, "total_step": step, "length_mean": exact, "length_std": 0.0,
                        "success_rate": 1.0, "return_mean": 0.0, "exact_length": exact, "optimal_length": 10.0,
                        "exact_value": 0.0, "optimal_value": 0.0})
        log.write()


def test_ranking_by_steps_to_optimum(tmp_path):
    _, cfg, points = load_tune(write_tune(tmp_path, grid={"levels.grid.algorithm.learning_rate": [0.1, 0.2, 0.5]}))
    for (_, exp), hits in zip(points, ([3000, None], [1000, 2000], [None, None])):
        _fake_runs(exp, hits)
    rows = rank(points, cfg)
    assert [r["levels.grid.algorithm.learning_rate"] for r in rows] == [0.2, 0.1, 0.5]
    assert rows[0]["steps_to_optimum"] == 1500 and rows[0]["seeds_within"] == 2
    assert rows[1]["steps_to_optimum"] == math.inf and rows[1]["seeds_within"] == 1  # median of 3000 and never
    assert rows[2]["final_gap"] == pytest.approx(1.0)


@pytest.mark.parametrize("fields, where", [
    ({"metric": "speed"}, "metric"),
    ({"grid": {"levels.grid.algorithm.learning_rate": 0.1}}, "grid.levels.grid.algorithm.learning_rate"),
    ({"grid": {}}, "grid"),
    ({"grid": {"levels.grid.algorithm.learning_rate": [-1.0]}}, "levels.grid.algorithm.learning_rate"),
    ({"grid": {"levels.nope.algorithm.learning_rate": [0.1]}}, "--set levels.nope"),
    ({"bogus": 1}, "bogus"),
])
def test_bad_tune_configs_name_the_field(tmp_path, fields, where):
    with pytest.raises(ConfigError) as err:
        load_tune(write_tune(tmp_path, **fields))
    assert err.value.where == where


def test_bad_tune_and_plot_input_on_the_command_line(tmp_path, capsys):
    for argv, message in ((["tune", "--params", str(tmp_path / "none.yaml")], "none.yaml: no such file"),
                          (["tune", "--params", write_tune(tmp_path, metric="speed")], "error: metric:"),
                          (["plot", "fig9"], "error: fig9: neither a figure"),
                          (["plot", str(tmp_path)], f"error: {tmp_path}:"),
                          (["plot", "fig2a", "--ci", "wide"], "error: multinav plot: argument --ci")):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("error:") and message in err and err.count("\n") == 1, err
    assert not (tmp_path / "out").exists()


def test_tune_runs_the_grid_through_ray_and_ranks_it(tmp_path, monkeypatch, capsys, ray_local):
    """From a working directory with relative paths, --out and --set: the ranking, and Tune's files as a Tune user
    reads them (a trial per run, its config the swept keys and the seed, every evaluation reported)."""
    monkeypatch.chdir(tmp_path)
    write_tune(tmp_path, grid={"levels.grid.algorithm.total_steps": [300, 20000]}, metric="final_gap", out=None)
    assert main(["tune", "--params", "grid.yaml", "--out", "runs", "--set", "levels.grid.evaluation.interval=500"]) == 0
    stdout = capsys.readouterr().out
    tune_dir = tmp_path / "runs" / ".tune" / "grid"
    assert f"Tune's files (results, TensorBoard): {tune_dir}" in stdout
    ranking = (tmp_path / "runs" / "grid-ranking.csv").read_text().splitlines()
    assert len(ranking) == 3
    # 20000 steps converge on 4-rooms, 300 cannot: the longer budget ranks first.
    assert ranking[1].split(",")[1] == "20000" and ranking[1].startswith("grid-total_steps=20000,")

    trials = sorted(p.parent for p in tune_dir.glob("*/params.json"))
    configs = sorted((json.loads((t / "params.json").read_text()) for t in trials), key=lambda c: sorted(c.items()))
    assert configs == [{"levels.grid.algorithm.total_steps": steps, "seed": seed}
                       for steps in (300, 20000) for seed in (0, 1)]
    for trial in trials:
        steps = json.loads((trial / "params.json").read_text())["levels.grid.algorithm.total_steps"]
        reports = [json.loads(line) for line in (trial / "result.json").read_text().splitlines()]
        assert all("config" not in r for r in reports)
        evaluations = [r for r in reports if r["event"] == "evaluation"]
        assert [r["step"] for r in evaluations] == list(range(0, steps, 500)) + [steps]  # every one, --set's interval
        assert reports[-1]["event"] == "finished"
        if steps == 20000:  # 41 evaluations in well under a second: the first at once, the rest in one batch
            assert len({r["training_iteration"] for r in reports}) <= 4
        # TensorBoard: every evaluation at its total_step (Tune's own loggers would have drawn one point per batch)
        assert tensorboard_steps(trial, "ray/tune/exact_length") == [r["total_step"] for r in evaluations]


def tensorboard_steps(trial: Path, tag: str) -> list[int]:
    """The steps of ``tag``'s scalars in a trial's TensorBoard event file, in order."""
    import struct

    from tensorboardX.proto import event_pb2

    data, steps, at = next(trial.glob("events.out.tfevents.*")).read_bytes(), [], 0
    while at < len(data):  # TFRecord: length (8 bytes), its CRC (4), the event, its CRC (4)
        (length,) = struct.unpack("<Q", data[at:at + 8])
        event = event_pb2.Event.FromString(data[at + 12:at + 12 + length])
        steps += [event.step for value in event.summary.value if value.tag == tag]
        at += 16 + length
    return steps
