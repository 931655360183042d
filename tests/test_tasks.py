"""Task automata and office fluents (docs/reference.md §Automata, §Fluents), and the product's reward, termination
and observations."""

import hashlib
import itertools

from pathlib import Path

import numpy as np
import pytest

from multinav.envs.abstract_rooms import AbstractRoomsEnv
from multinav.envs.grid_rooms import INTERACT, GridRoomsEnv
from multinav.config import ConfigError, EnvConfig, TaskConfig, from_dict, to_dict
from multinav.envs.factory import make_env
from multinav.envs.registration import make_from_sections
from multinav.envs.automaton import DFA, Guard
from multinav.envs.fluents import OfficeHidden
from multinav.envs.product import TaskProduct
from multinav.envs.tasks import OFFICE_FORMULA, OfficeTask, ReachTask, Task, reach_formula
from multinav.tabular.value_iteration import expected_length, value_iteration

PROPOSITIONS = ("out1", "in1", "out2", "in2", "closed", "person", "bip")
ALL_INTERPRETATIONS = [frozenset(c) for n in range(8) for c in itertools.combinations(PROPOSITIONS, n)]
Q0, Q1, Q2, Q3, Q4, Q5, Q6, Q7, QA, QS = range(10)


def office_reference(q: int, f: frozenset) -> int:
    """The office transition table of docs/reference.md §Office automaton, written out apart from the task's guards."""
    if q == Q0:
        return Q0 if "out1" not in f else (Q4 if "closed" in f else Q1)
    if q == Q1:
        return Q1 if "in1" not in f else (Q2 if "person" in f else Q3)
    if q in (Q2, Q3):
        return Q4 if ("bip" in f) == (q == Q2) else QS
    if q == Q4:
        return Q4 if "out2" not in f else (QA if "closed" in f else Q5)
    if q == Q5:
        return Q5 if "in2" not in f else (Q6 if "person" in f else Q7)
    if q in (Q6, Q7):
        return QA if ("bip" in f) == (q == Q6) else QS
    return QS


def test_office_dfa_every_transition():
    dfa = OfficeTask().dfa
    assert dfa.state_names == ("q0", "q1", "q2", "q3", "q4", "q5", "q6", "q7", "qA", "qS")
    assert (dfa.initial, dfa.accepting, dfa.sink) == (Q0, frozenset({QA}), QS)
    for q, f in itertools.product(range(10), ALL_INTERPRETATIONS):
        assert dfa.step(q, f) == office_reference(q, f), (q, sorted(f))


def test_office_dfa_named_edges():
    dfa = OfficeTask().dfa
    assert dfa.step(Q0, frozenset({"out1", "closed"})) == Q4
    assert dfa.step(Q0, frozenset({"in1", "person"})) == Q0  # entering room 1 without its entrance: nothing
    assert dfa.step(Q0, frozenset({"out2"})) == Q0  # room 2 before room 1 does not count
    assert dfa.step(Q2, frozenset({"bip", "out2"})) == Q4  # in q2 only bip matters
    assert dfa.step(Q7, frozenset({"in2", "person"})) == QA


def test_reach_dfa():
    for goal, fluent in (("y", "yellow"), ("G", "gray"), ("Z", "Z")):
        task = ReachTask(goal)
        dfa = task.dfa
        assert (dfa.n_states, dfa.initial, dfa.accepting, dfa.sink) == (3, 0, frozenset({1}), 2)
        assert dfa.step(0, frozenset({fluent})) == 1
        assert dfa.step(0, frozenset({"red"})) == 0
        assert dfa.step(1, frozenset({"red"})) == dfa.step(1, frozenset({fluent})) == 2
        assert dfa.step(2, frozenset({fluent})) == 2
        assert task.fluents(goal, True, None) == frozenset({fluent})


def test_guard_and_incomplete_dfa():
    guard = Guard.parse("out1 & !closed")
    assert guard == Guard(frozenset({"out1"}), frozenset({"closed"}))
    assert guard.holds(frozenset({"out1", "bip"})) and not guard.holds(frozenset({"out1", "closed"}))
    assert Guard.parse("true").holds(frozenset())
    with pytest.raises(ValueError, match="no edge of state a matches"):  # found when the table is built
        DFA.from_table({"a": [("x", "b")], "b": [("true", "b")]}, initial="a", accepting={"b"}, sink=None)


def test_dfa_steps_by_table_lookup():
    dfa = OfficeTask().dfa
    assert dfa.atoms == ("bip", "closed", "in1", "in2", "out1", "out2", "person")
    assert len(dfa.delta) == 10 and all(len(row) == 128 for row in dfa.delta)
    k = dfa.interpretation(frozenset({"out1", "closed", "red"}))  # a fluent that is not an atom does not count
    assert k == 0b10010 and dfa.step(Q0, frozenset({"out1", "closed"})) == dfa.delta[Q0][k] == Q4


@pytest.mark.parametrize("closed", [False, True])
@pytest.mark.parametrize("person", [False, True])
@pytest.mark.parametrize("bip", [False, True])
def test_office_fluents(closed, person, bip):
    task = OfficeTask()
    hidden = OfficeHidden(door1_closed=closed, door2_closed=closed, person1=person, person2=person)
    extra = {"bip"} if bip else set()
    expected = {
        "r": {"out1"} | ({"closed"} if closed else set()),
        "g": {"in1"} | ({"person"} if person else set()),
        "b": {"out2"} | ({"closed"} if closed else set()),
        "y": {"in2"} | ({"person"} if person else set()),
        "G": set(),
    }
    for letter, fluents in expected.items():
        assert task.fluents(letter, bip, hidden) == frozenset(fluents | extra), letter


def test_office_fluents_rooms_independent():
    task = OfficeTask()
    hidden = OfficeHidden(door1_closed=True, door2_closed=False, person1=False, person2=True)
    assert task.fluents("r", False, hidden) == {"out1", "closed"}
    assert task.fluents("b", False, hidden) == {"out2"}
    assert task.fluents("g", False, hidden) == {"in1"}
    assert task.fluents("y", True, hidden) == {"in2", "person", "bip"}


def test_office_fluent_outcomes_marginalise():
    task = OfficeTask(p_closed=0.3, p_person=0.8)
    assert dict(task.fluent_outcomes("r", False)) == pytest.approx({frozenset({"out1", "closed"}): 0.3,
                                                                    frozenset({"out1"}): 0.7})
    assert dict(task.fluent_outcomes("y", True)) == pytest.approx({frozenset({"in2", "person", "bip"}): 0.8,
                                                                   frozenset({"in2", "bip"}): 0.2})
    assert dict(task.fluent_outcomes("G", False)) == pytest.approx({frozenset(): 1.0})
    assert dict(OfficeTask(p_closed=0.0).fluent_outcomes("b", False)) == pytest.approx({frozenset({"out2"}): 1.0})


def test_office_hidden_is_bernoulli_per_episode():
    task, rng = OfficeTask(p_closed=0.2, p_person=0.7), np.random.default_rng(0)
    draws = np.array([task.sample_hidden(rng) for _ in range(20000)], dtype=float)
    assert np.allclose(draws.mean(axis=0), [0.2, 0.2, 0.7, 0.7], atol=0.015)
    assert abs(np.corrcoef(draws[:, 0], draws[:, 1])[0, 1]) < 0.03


def test_product_reward_only_on_entering_accepting():
    env = TaskProduct(AbstractRoomsEnv("rooms4", "r", fail_p=0.0, time_limit=30), ReachTask("y"))
    b, g, r, y = range(4)
    assert env.observation_space.nvec.tolist() == [4, 3]
    obs, info = env.reset(seed=0)
    assert obs.tolist() == [r, 0] and info["automaton_state"] == 0
    obs, reward, terminated, truncated, info = env.step(g)
    assert (obs.tolist(), reward, terminated, truncated) == ([g, 0], 0.0, False, False)
    assert info["fluents"] == {"green"}
    obs, reward, terminated, truncated, info = env.step(y)
    assert (obs.tolist(), reward, terminated, truncated) == ([y, 1], 1.0, True, False)
    assert info["automaton_state"] == 1 and env.state_id(obs) == y * 3 + 1


def test_product_initial_observation_not_read():
    # Starting inside the goal room: the automaton reads only what follows the first action.
    env = TaskProduct(AbstractRoomsEnv("rooms4", "y", fail_p=0.0), ReachTask("y"))
    obs, _ = env.reset(seed=0)
    assert obs.tolist() == [3, 0]
    assert env.step(3)[1:3] == (1.0, True)


def test_product_sink_does_not_terminate():
    env = TaskProduct(AbstractRoomsEnv("office", "G", fail_p=0.0, time_limit=10, interact_action=True), OfficeTask())
    G, b, g, r, y = range(5)
    env.reset(seed=0)
    env.hidden = OfficeHidden(door1_closed=False, door2_closed=False, person1=True, person2=False)
    assert env.step(r)[0].tolist() == [r, Q1]
    assert env.step(g)[0].tolist() == [g, Q2]
    obs, reward, terminated, truncated, info = env.step(r)  # no interaction with the person: failure
    assert (obs.tolist(), reward, terminated, truncated) == ([r, QS], 0.0, False, False)
    results = [env.step(a)[1:4] for a in (G, b, y, 5, y, g, r)]
    assert results == [(0.0, False, False)] * 6 + [(0.0, False, True)]


def test_product_office_completion_on_grid():
    env = TaskProduct(GridRoomsEnv("office", (9, 1), fail_p=0.0), OfficeTask())
    assert env.observation_space.nvec.tolist() == [21, 11, 10]
    env.reset(seed=0)
    env.hidden = OfficeHidden(door1_closed=True, door2_closed=False, person1=False, person2=True)
    left, up, right, down = range(4)
    path = [right] + [down] * 4 + [left] * 5  # (9,1) → (10,1) → (10,5) → (5,5), the entrance of room 1
    states = [env.step(a)[0].tolist() for a in path]
    assert states[-1] == [5, 5, Q4]  # closed door 1: room 1 done
    assert all(s[2] == Q0 for s in states[:-1])
    path = [right] * 11 + [up, up]  # (16,5) entrance of room 2, then (16,3) inside
    states = [env.step(a)[0].tolist() for a in path]
    assert states[10] == [16, 5, Q5] and states[-1] == [16, 3, Q6]
    obs, reward, terminated, truncated, info = env.step(INTERACT)
    assert (obs.tolist(), reward, terminated, info["fluents"]) == ([16, 3, QA], 1.0, True, {"in2", "person", "bip"})


def test_product_box_observation():
    from gymnasium import spaces

    class Line(AbstractRoomsEnv):
        """The abstract rooms seen through a Box observation (the continuous level's case)."""

        def __init__(self):
            super().__init__("rooms4", "r", fail_p=0.0)
            self.observation_space = spaces.Box(0.0, 3.0, shape=(1,), dtype=np.float32)

        def reset(self, **kwargs):
            room, info = super().reset(**kwargs)
            return np.array([room], dtype=np.float32), info

        def step(self, action):
            room, *rest = super().step(action)
            return (np.array([room], dtype=np.float32), *rest)

        def room_letter(self, obs):
            return super().room_letter(int(obs[0]))

    env = TaskProduct(Line(), ReachTask("g"))
    assert isinstance(env.observation_space, spaces.Dict)
    obs, _ = env.reset(seed=0)
    assert obs["automaton"] == 0 and obs["state"].tolist() == [2.0] and env.observation_space.contains(obs)
    obs, reward, terminated, _, _ = env.step(1)
    assert (obs["automaton"], reward, terminated) == (1, 1.0, True)


# ====================================================================================================== formulas
OFFICE_GRID = {"kind": "grid_rooms", "map": "office", "start": [9, 1], "fail_p": 0.04, "time_limit": 70}
OFFICE_ABSTRACT = {"kind": "abstract_rooms", "map": "office", "start": "G", "fail_p": 0.1, "time_limit": 30}
ROOMS8_GRID = {"kind": "grid_rooms", "map": "rooms8", "start": [2, 3], "fail_p": 0.04, "time_limit": 70}
OFFICE_AS_FORMULA = {"kind": "ldlf", "formula": OFFICE_FORMULA, "fluents": "office"}


def observation_digest(env, steps: int = 3000, seed: int = 3) -> str:
    """Observations, rewards and ends of a fixed-seed run acting 80% optimally (so every automaton state is visited)."""
    policy = value_iteration(env.model, 0.98)[1].argmax(axis=1)
    rng, digest = np.random.default_rng(seed), hashlib.sha256()
    obs, _ = env.reset(seed=seed)
    for _ in range(steps):
        a = int(policy[env.state_id(obs)]) if rng.random() < 0.8 else int(rng.integers(env.action_space.n))
        obs, r, term, trunc, _ = env.step(a)
        digest.update(np.asarray(obs, dtype=np.int64).tobytes() + bytes([int(r), term, trunc]))
        if term or trunc:
            obs, _ = env.reset()
    return digest.hexdigest()[:16]


# Recorded with the hand-coded automata before tasks became formulas (commit 9021665): the numbering of the office
# (q0..q7 = 0..7, qA = 8, qS = 9) and reach (q0, qA, qS = 0, 1, 2) automata, which checkpoints are indexed by.
@pytest.mark.parametrize("env, tasks, digest", [
    (OFFICE_GRID, [{"kind": "office"}, OFFICE_AS_FORMULA], "7d0f9f1fe03cedc9"),
    (OFFICE_ABSTRACT, [{"kind": "office"}, OFFICE_AS_FORMULA], "eebf1b6f9c19a259"),
    (ROOMS8_GRID, [{"kind": "reach", "goal": "G"},
                   {"kind": "ldlf", "formula": "<(!gray)*; gray>end", "fluents": "rooms"}], "26294a7c4230aa49"),
])
def test_paper_tasks_unchanged_as_formulas(env, tasks, digest):
    for task in tasks:
        product = make_from_sections(env, task)
        assert type(product.task) in (OfficeTask, ReachTask)  # recognised: the hand-coded numbering
        assert observation_digest(product) == digest


@pytest.mark.parametrize("env, formula, length", [
    ({"kind": "grid_rooms", "map": "rooms4", "start": [1, 9], "fail_p": 0.04, "time_limit": 50},
     "<(!yellow)*; yellow>end", 11.4805),
    (ROOMS8_GRID, "<(!gray)*; gray>end", 27.2055),
    ({**OFFICE_GRID, "fail_p": 0.0}, OFFICE_FORMULA, 24.75),
])
def test_exact_optima_of_the_formulas(env, formula, length):
    """The paper's optima (docs/reference.md §Exact figures; the office's deterministic mean over doors and persons)
    from the formulas."""
    product = make_from_sections(env, {"kind": "ldlf", "formula": formula,
                                       "fluents": "office" if formula == OFFICE_FORMULA else "rooms"})
    policy = value_iteration(product.model, 0.98)[1].argmax(axis=1)
    assert expected_length(product.model, policy) == pytest.approx(length, abs=5e-5)


def test_aliases_load_canonical():
    """A run written with an alias or with its formula is the same config (run identity compares to_dict)."""
    def loaded(section):
        return to_dict(from_dict(TaskConfig, section, "task"))

    office = loaded({"kind": "office"})
    assert office == loaded(OFFICE_AS_FORMULA) == loaded({**OFFICE_AS_FORMULA, "params": {}})
    assert office == {"kind": "ldlf", "goal": None, "formula": OFFICE_FORMULA, "fluents": "office", "params": {}}
    assert loaded({"kind": "office", "params": {"p_closed": 0.3}})["params"] == {"p_closed": 0.3}
    for goal, colour in (("G", "gray"), ("y", "yellow")):
        formula = {"kind": "ldlf", "formula": f"<(!{colour})*; {colour}>end", "fluents": "rooms"}
        assert loaded({"kind": "reach", "goal": goal, "params": {}}) == loaded(formula)
        assert reach_formula(goal) == formula["formula"]
    assert loaded(office) == office  # canonical is a fixed point


def test_bundled_experiments_same_runs_as_with_aliases():
    """Every bundled experiment that names a paper task by formula has the run identity of its alias version."""
    import yaml

    from multinav.run_record import run_identity

    root = Path(__file__).resolve().parent.parent
    aliases = {OFFICE_FORMULA: {"kind": "office"}, reach_formula("G"): {"kind": "reach", "goal": "G"},
               reach_formula("y"): {"kind": "reach", "goal": "y"}}
    checked = []
    for path in sorted(root.glob("experiments/*/*.yaml")) + [root / "multinav" / "default.yaml"]:
        config, old = yaml.safe_load(path.read_text()), yaml.safe_load(path.read_text())
        tasks = [level["task"] for level in old.get("levels", [])]  # derived experiments (base + set) have none
        if not any(task.get("formula") in aliases for task in tasks):
            continue
        for level in old["levels"]:
            level["task"] = aliases[level["task"]["formula"]]
        assert run_identity(config) == run_identity(old), path
        checked.append(path.parent.name)
    assert {"fig2a", "fig2b", "fig3", "fig4", "fig6", "multinav"} <= set(checked) and len(checked) >= 16


def test_formula_task_config_errors():
    def error(section):
        with pytest.raises(ConfigError) as err:
            make_env(EnvConfig(**ROOMS8_GRID), from_dict(TaskConfig, section, "lvl.task"), "lvl")
        return str(err.value)

    assert error({"kind": "ltlf", "fluents": "rooms"}) == "lvl.task.formula: an ltlf task needs a formula"
    assert error({"kind": "ltlf", "formula": "F gray"}).startswith("lvl.task.fluents: a formula needs")
    assert error({"kind": "ltlf", "formula": "F (gray", "fluents": "rooms"}) == (
        "lvl.task.formula: position 8: expected ')', got the end of the formula (read as LTLf, the task's kind)")
    assert error({"kind": "ltlf", "formula": "F purple", "fluents": "rooms"}) == (
        "lvl.task.formula: atom 'purple' is not a fluent of rooms (its fluents: brown, gray, blue, green, orange, "
        "pink, red, yellow)")
    assert error({"kind": "ldlf", "formula": "<true*; red>end", "fluents": "office"}).startswith(
        "lvl.task.formula: atom 'red' is not a fluent of office")
    assert error({"kind": "office", "formula": OFFICE_FORMULA}) == "lvl.task.formula: an alias (office) has no formula"
    assert error({"kind": "ltlf", "formula": "F gray", "fluents": "rooms", "goal": "G"}).startswith("lvl.task.goal")
    assert error({"kind": "ltlf", "formula": "F gray", "fluents": "rooms", "params": {"p": 1}}).startswith(
        "lvl.task.params: rooms fluents take no params")


def test_formula_task_on_abstract_rooms():
    """Visit blue, then red, never yellow: reward on the step that completes it, the sink on yellow."""
    task = {"kind": "ltlf", "formula": "F(blue & F red) & G !yellow", "fluents": "rooms"}
    env = make_from_sections({"kind": "abstract_rooms", "map": "rooms8", "start": "g", "time_limit": 30}, task)
    assert type(env.task) is Task and env.task.rooms == ("b", "r", "y") and env.action_space.n == 8
    B, G, b, g, o, p, r, y = range(8)
    env.reset(seed=0)
    steps = [env.step(a)[1:3] for a in (r, g, b, g, r)]  # red before blue does not count
    assert steps == [(0.0, False)] * 4 + [(1.0, True)]
    env.reset(seed=0)
    states = [env.step(a)[0][-1] for a in (r, y, r, g, b, g, r)]  # yellow first: never completed any more
    assert states[0] != env.task.dfa.sink and states[1:] == [env.task.dfa.sink] * 6
    model = env.model  # the exact model follows the same automaton
    v, _ = value_iteration(model, 0.9)
    assert v[env.state_id(env.reset(seed=0)[0])] == pytest.approx(0.9 ** 2)  # b, g, r: the 3rd step is rewarded


def test_formula_keeps_the_abstract_interact_action():
    assert make_from_sections(OFFICE_ABSTRACT, OFFICE_AS_FORMULA).action_space.n == 6
    assert make_from_sections({**OFFICE_ABSTRACT, "map": "rooms8", "start": "g"},
                              {"kind": "ltlf", "formula": "F gray", "fluents": "rooms"}).action_space.n == 8


def test_hidden_variable_read_twice_is_caught():
    """The exact model draws closed afresh per step: valid only if each door is read at most once per episode."""
    twice = {"kind": "ldlf", "formula": "<true*; out1 & closed; true*; out1 & !closed>end", "fluents": "office"}
    product = make_from_sections({**OFFICE_GRID, "kind": "continuous_rooms", "start": [16, 6]}, twice)  # no model
    problem = product.task.exact_model_problem(product.rooms_map.rooms)
    assert problem.startswith("the automaton may read hidden variable door1_closed twice in an episode")
    with pytest.raises(ConfigError, match="^lvl.task: the automaton may read hidden variable door1_closed twice"):
        make_env(EnvConfig(**OFFICE_GRID), from_dict(TaskConfig, twice, "lvl.task"), "lvl")
    assert OfficeTask().exact_model_problem(product.rooms_map.rooms) is None
    # Revisiting an open door's entrance reads it again: in truth it stays open, the per-step model redraws it.
    again = {"kind": "ltlf", "formula": "F(out1 & closed)", "fluents": "office"}
    with pytest.raises(ConfigError, match="door1_closed twice"):
        make_env(EnvConfig(**OFFICE_GRID), from_dict(TaskConfig, again, "lvl.task"), "lvl")
    once = {"kind": "ltlf", "formula": "!out1 U (out1 & closed)", "fluents": "office"}  # the first visit decides
    assert make_env(EnvConfig(**OFFICE_GRID), from_dict(TaskConfig, once, "lvl.task"), "lvl").model.n_states > 0


def test_rooms8_sequence_reaches_its_optimum_through_the_hierarchy(tmp_path):
    """The bundled LTLf task of three stages: the shaped grid's passive policy ends within 5% of the exact optimum."""
    from multinav.evaluation import read_csv
    from multinav.experiment import load_experiment
    from multinav.run_store import run_one

    exp = load_experiment("experiments/tasks/rooms8-sequence.yaml", [f"out={tmp_path}"])
    assert exp.levels[1].task.formula == "F(blue & F(orange & F gray)) & (!pink U blue)"
    run_one(exp, 0)
    last = read_csv(exp.run_dir(0) / "logs/grid/evaluation.csv")[-1]
    assert last["optimal_length"] == pytest.approx(39.6667, abs=1e-4)
    assert last["exact_length"] <= 1.05 * last["optimal_length"]
