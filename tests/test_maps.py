"""Bundled maps (docs/reference.md §Maps) and every validation error of a map."""

from collections import Counter

import pytest

from multinav.config import ConfigError, EnvConfig, TaskConfig
from multinav.envs.maps import MapError, RoomsMap
from multinav.envs.factory import make_env


def pairs(*names: str) -> frozenset[frozenset[str]]:
    return frozenset(frozenset(n) for n in names)


@pytest.mark.parametrize("name, width, height, n_free", [
    ("rooms4", 11, 11, 68), ("rooms8", 25, 11, 144), ("office", 21, 11, 152), ("office19", 19, 11, 136),
])
def test_bundled_map_sizes(name, width, height, n_free):
    rooms_map = RoomsMap.load(name)
    assert (rooms_map.width, rooms_map.height, len(rooms_map.free_cells)) == (width, height, n_free)


def test_cell_counts():
    counts = {"rooms4": dict(g=18, y=20, r=16, b=14), "rooms8": dict(g=17, b=16, o=21, p=29, r=18, y=17, B=22, G=4)}
    for name, expected in counts.items():
        rooms_map = RoomsMap.load(name)
        assert Counter(rooms_map.letter(c) for c in rooms_map.free_cells) == expected


def test_rooms_in_ascii_order():
    assert RoomsMap.load("rooms8").rooms == ("B", "G", "b", "g", "o", "p", "r", "y")
    assert RoomsMap.load("office").rooms == ("G", "b", "g", "r", "y")


def test_rooms8_doorways_exactly():
    expected = {
        frozenset("bg"): (((5, 2), (6, 2)),), frozenset("gr"): (((3, 4), (3, 5)),),
        frozenset("ry"): (((5, 7), (6, 7)),), frozenset("py"): (((10, 8), (11, 8)),),
        frozenset("op"): (((15, 2), (16, 2)),), frozenset("Bo"): (((16, 5), (16, 6)),),
        frozenset("Bp"): (((14, 7), (15, 7)),), frozenset("BG"): (((21, 7), (22, 7)),),
    }
    assert RoomsMap.load("rooms8").doorways == expected


def test_rooms4_doorways_exactly():
    expected = {
        frozenset("gy"): (((5, 2), (6, 2)),), frozenset("gr"): (((2, 5), (2, 6)),),
        frozenset("br"): (((4, 7), (5, 7)),), frozenset("by"): (((8, 5), (8, 6)),),
    }
    assert RoomsMap.load("rooms4").doorways == expected


def test_office_edges():
    assert RoomsMap.load("office").edges == pairs("Gr", "Gb", "rg", "by")
    assert len(RoomsMap.load("office").doorways[frozenset("Gr")]) == 4


def test_add_and_remove_edges():
    rooms8 = RoomsMap.load("rooms8")
    wrong = rooms8.with_edges(add=[["p", "G"]]).with_edges(add=[["b", "p"]])
    assert wrong.edges == rooms8.edges | pairs("pG", "bp")
    assert rooms8.with_edges(remove=[["g", "b"]]).edges == rooms8.edges - pairs("gb")
    # An added edge can be removed again; an edge that is not there cannot.
    assert wrong.with_edges(remove=[["G", "p"]]).edges == rooms8.edges | pairs("bp")
    with pytest.raises(MapError, match="not edges"):
        rooms8.with_edges(remove=[["g", "y"]])
    with pytest.raises(MapError, match="not a pair"):
        rooms8.with_edges(add=[["g", "g"]])
    with pytest.raises(MapError, match="not in map"):
        rooms8.with_edges(add=[["g", "z"]])


@pytest.mark.parametrize("text, message", [
    ("#####\n#gg#\n#####", "not rectangular"),
    ("#####\n#ggg \n#####", "only '#' and room letters"),
    ("#####\n#g.g#\n#####", "only '#' and room letters"),
    ("#####\n#ggg#\n##g##", "not closed"),
    ("#######\n#gg#rr#\n#######", "not reachable"),
])
def test_map_validation_errors(text, message):
    with pytest.raises(MapError, match=message):
        RoomsMap.load(text)


def test_unknown_map_name():
    with pytest.raises(MapError, match="neither a bundled map"):
        RoomsMap.load("rooms5")


def test_bad_start_and_unknown_goal():
    rooms4 = RoomsMap.load("rooms4")
    for start in [(0, 0), (5, 1), (11, 3), (-1, 2)]:
        with pytest.raises(MapError, match="not a free cell"):
            rooms4.validate_start(start)
    rooms4.validate_start((1, 9))
    with pytest.raises(MapError, match="not in map"):
        rooms4.validate_room("G")


def test_config_errors_name_their_field():
    grid, reach = dict(kind="grid_rooms", map="rooms4", start=[1, 9]), dict(kind="reach", goal="y")
    cases = [
        (dict(grid, map="rooms5"), reach, "lvl.env.map"),
        (dict(grid, start=None), reach, "lvl.env.start"),
        (dict(grid, start=[0, 0]), reach, "lvl.env.start"),
        (dict(grid, start="r"), reach, "lvl.env.start"),
        (dict(grid, kind="abstract_rooms", start="G"), reach, "lvl.env.start"),
        (dict(grid, kind="abstract_rooms", start="r", add_edges=[["r", "z"]]), reach, "lvl.env.add_edges"),
        (dict(grid, kind="abstract_rooms", start="r", remove_edges=[["r", "y"]]), reach, "lvl.env.remove_edges"),
        (grid, dict(kind="reach", goal="G"), "lvl.task.goal"),
        (grid, dict(kind="office", params={"room1": ["r", "P"]}), "lvl.task.params"),  # no room P in rooms4
        (grid, dict(kind="office", params={"p_closed": 2.0}), "lvl.task.params"),
        (grid, dict(kind="reach", goal="y", params={"p_closed": 0.5}), "lvl.task.params"),
        (dict(grid, params={"speed": 1}), reach, "lvl.env.params"),
    ]
    for env, task, where in cases:
        with pytest.raises(ConfigError) as err:
            make_env(EnvConfig(**env), TaskConfig(**task), "lvl")
        assert err.value.where == where, (env, task, str(err.value))
    with pytest.raises(ConfigError) as err:
        make_env(EnvConfig(**dict(grid, start=None)), TaskConfig(**reach))
    assert err.value.where == "env.start"
