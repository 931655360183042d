"""Experiment configs: loading, --set overrides addressed by level name, and one-line errors naming the field."""

from pathlib import Path

import pytest
import yaml

from multinav.config import ConfigError, to_dict
from multinav.experiment import load_experiment

ROOT = Path(__file__).resolve().parent.parent
EXPERIMENTS = sorted((ROOT / "experiments").rglob("*.yaml"))


@pytest.mark.parametrize("path", EXPERIMENTS, ids=lambda p: str(p.relative_to(ROOT / "experiments")))
def test_every_bundled_experiment_loads_and_round_trips(path):
    exp = load_experiment(str(path))
    assert exp.levels
    again = load_experiment(str(path))
    assert to_dict(again) == to_dict(exp)


def test_bundled_experiments_sharing_a_name_are_the_same_experiment():
    """Outputs go to <out>/<name>: two files may share a name (Fig. 3's "ours" is Fig. 2b's) only if they are the
    same experiment, or their runs would be refused as "made by a different config"."""
    from multinav.run_record import run_identity

    by_name = {}
    for path in EXPERIMENTS:
        exp = load_experiment(str(path))
        by_name.setdefault(exp.name, []).append(run_identity(to_dict(exp.for_seed(exp.run_seeds[0]))))
    for name, identities in by_name.items():
        assert all(identity == identities[0] for identity in identities), name


def test_default_is_the_8_rooms_hierarchy_with_one_seed():
    exp = load_experiment(None)
    assert [level.name for level in exp.levels] == ["abstract", "grid"]
    assert exp.run_seeds == [0]
    assert exp.levels[1].shaping.source == "abstract"
    assert exp.levels[1].algorithm.total_steps == 290000


def test_set_addresses_levels_by_name_and_parses_values():
    exp = load_experiment(None, ["levels.grid.algorithm.total_steps=20000", "levels.grid.env.map=rooms4",
                                 "levels.abstract.env.add_edges=[[p, G]]", "runs=3"])
    grid = exp.levels[1]
    assert grid.algorithm.total_steps == 20000 and grid.env.map == "rooms4"
    assert exp.levels[0].env.add_edges == [["p", "G"]]
    assert exp.run_seeds == [0, 1, 2]


def _write(tmp_path, raw) -> str:
    path = tmp_path / "exp.yaml"
    path.write_text(yaml.safe_dump(raw))
    return str(path)


@pytest.mark.parametrize("override, where", [
    ("levels.grid.algorithm.learning_rate=-1", "levels.grid.algorithm.learning_rate"),
    ("levels.grid.algorithm.total_steps=ten", "levels.grid.algorithm.total_steps"),
    ("levels.grid.algorithm.bogus=1", "levels.grid.algorithm.bogus"),
    ("levels.grid.env.fail_p=1.5", "levels.grid.env.fail_p"),
    ("levels.grid.env.kind=hexagons", "levels.grid.env.kind"),
    ("levels.grid.algorithm.kind=sarsa", "levels.grid.algorithm.kind"),
    ("levels.grid.shaping.from=nowhere", "levels.grid.shaping.from"),
    ("levels.grid.evaluation.interval=0", "levels.grid.evaluation.interval"),
    ("levels.nope.env.map=rooms4", "--set levels.nope"),
    ("runs=0", "runs"),
    ("levels.grid.task.kind=office", "levels.grid.task.formula"),  # an alias has no formula
])
def test_bad_values_name_their_field(override, where):
    with pytest.raises(ConfigError) as err:
        load_experiment(None, [override])
    assert err.value.where == where, str(err.value)


def test_shaping_from_a_lower_level_is_an_error(tmp_path):
    raw = yaml.safe_load((ROOT / "experiments/fig2b/rooms8-shaped.yaml").read_text())
    raw["levels"][0]["shaping"] = {"from": "grid"}
    with pytest.raises(ConfigError, match="is not above this level"):
        load_experiment(_write(tmp_path, raw))


def test_duplicate_level_names_are_an_error(tmp_path):
    raw = yaml.safe_load((ROOT / "experiments/fig2b/rooms8-q.yaml").read_text())
    raw["levels"].append(raw["levels"][0])
    with pytest.raises(ConfigError, match="duplicate level name"):
        load_experiment(_write(tmp_path, raw))


def test_missing_file_and_bad_yaml(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        load_experiment(str(tmp_path / "missing.yaml"))
    bad = tmp_path / "bad.yaml"
    bad.write_text("levels: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_experiment(str(bad))
