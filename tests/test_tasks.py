"""Task automata (facts §2.2), office fluents (§1.5) and the product's reward, termination and observations."""

import itertools

import numpy as np
import pytest

from multinav.envs.abstract_rooms import AbstractRoomsEnv
from multinav.envs.grid_rooms import INTERACT, GridRoomsEnv
from multinav.envs.tasks import DFA, Guard, OfficeHidden, OfficeTask, ReachTask, TaskProduct

PROPOSITIONS = ("out1", "in1", "out2", "in2", "closed", "person", "bip")
ALL_INTERPRETATIONS = [frozenset(c) for n in range(8) for c in itertools.combinations(PROPOSITIONS, n)]
Q0, Q1, Q2, Q3, Q4, Q5, Q6, Q7, QA, QS = range(10)


def office_reference(q: int, f: frozenset) -> int:
    """The office transition table of facts §2.2, written out independently of the task's guards."""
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
    partial = DFA.from_table({"a": [("x", "b")], "b": [("true", "b")]}, initial="a", accepting={"b"}, sink=None)
    with pytest.raises(ValueError, match="no sink"):
        partial.step(0, frozenset())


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
