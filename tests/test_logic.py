"""LTLf/LDLf formulas (multinav.envs.logic): parser, compiler to minimal DFAs, and the automaton command.

The compiler is checked against evaluators written here directly from the finite-trace semantics, independent of it.
"""

import itertools
import json
import random
import subprocess
import sys

import pytest

from multinav.envs.logic import (
    FF, TT, And, Always, Atom, Box, Const, Diamond, End, Equiv, Eventually, FormulaError, Implies, Next, Not, Or,
    Release, Sequence, Star, Union, Until, WeakNext, compile_formula, compile_tree, format_formula, parse,
)
from multinav.envs.logic import Test as RegexTest  # not collected by pytest
from multinav.envs.tasks import OFFICE_FORMULA, OfficeTask, reach_formula

ATOMS = ("a", "b", "c")


# ====================================================================================================== semantics
def is_prop(node) -> bool:
    if isinstance(node, (Atom, Const)):
        return True
    if isinstance(node, Not):
        return is_prop(node.arg)
    if isinstance(node, (And, Or, Implies, Equiv)):
        return is_prop(node.left) and is_prop(node.right)
    return False


def prop_holds(node, letter: frozenset) -> bool:
    if isinstance(node, Atom):
        return node.name in letter
    if isinstance(node, Const):
        return node.value
    if isinstance(node, Not):
        return not prop_holds(node.arg, letter)
    a, b = prop_holds(node.left, letter), prop_holds(node.right, letter)
    return {And: a and b, Or: a or b, Implies: (not a) or b, Equiv: a == b}[type(node)]


def ltlf_holds(node, trace: list, i: int = 0) -> bool:
    """Standard LTLf: trace nonempty, 0 <= i < len(trace)."""
    n = len(trace)
    if is_prop(node):
        return prop_holds(node, trace[i])
    if isinstance(node, Not):
        return not ltlf_holds(node.arg, trace, i)
    if isinstance(node, (And, Or, Implies, Equiv)):
        a, b = ltlf_holds(node.left, trace, i), ltlf_holds(node.right, trace, i)
        return {And: a and b, Or: a or b, Implies: (not a) or b, Equiv: a == b}[type(node)]
    if isinstance(node, Next):
        return i + 1 < n and ltlf_holds(node.arg, trace, i + 1)
    if isinstance(node, WeakNext):
        return i + 1 >= n or ltlf_holds(node.arg, trace, i + 1)
    if isinstance(node, Eventually):
        return any(ltlf_holds(node.arg, trace, j) for j in range(i, n))
    if isinstance(node, Always):
        return all(ltlf_holds(node.arg, trace, j) for j in range(i, n))
    if isinstance(node, Until):
        return any(ltlf_holds(node.right, trace, j) and all(ltlf_holds(node.left, trace, k) for k in range(i, j))
                   for j in range(i, n))
    assert isinstance(node, Release)
    return all(ltlf_holds(node.right, trace, j) or any(ltlf_holds(node.left, trace, k) for k in range(i, j))
               for j in range(i, n))


def regex_reach(regex, trace: list, i: int) -> set:
    """Positions j with (i, j) in the relation of a regex (0 <= i <= j <= len(trace))."""
    n = len(trace)
    if is_prop(regex):
        return {i + 1} if i < n and prop_holds(regex, trace[i]) else set()
    if isinstance(regex, RegexTest):
        return {i} if ldlf_holds(regex.formula, trace, i) else set()
    if isinstance(regex, Union):
        return regex_reach(regex.left, trace, i) | regex_reach(regex.right, trace, i)
    if isinstance(regex, Sequence):
        return {k for j in regex_reach(regex.left, trace, i) for k in regex_reach(regex.right, trace, j)}
    assert isinstance(regex, Star)
    seen, frontier = {i}, [i]
    while frontier:
        j = frontier.pop()
        for k in regex_reach(regex.arg, trace, j) - seen:
            seen.add(k)
            frontier.append(k)
    return seen


def ldlf_holds(node, trace: list, i: int = 0) -> bool:
    """LDLf at position 0 <= i <= len(trace) (i = len: the empty suffix, where end holds)."""
    if is_prop(node):  # a propositional formula as a formula: <φ>tt
        return i < len(trace) and prop_holds(node, trace[i])
    if isinstance(node, TT):
        return True
    if isinstance(node, FF):
        return False
    if isinstance(node, End):
        return i == len(trace)
    if isinstance(node, Not):
        return not ldlf_holds(node.arg, trace, i)
    if isinstance(node, (And, Or, Implies, Equiv)):
        a, b = ldlf_holds(node.left, trace, i), ldlf_holds(node.right, trace, i)
        return {And: a and b, Or: a or b, Implies: (not a) or b, Equiv: a == b}[type(node)]
    ends = regex_reach(node.regex, trace, i)
    if isinstance(node, Diamond):
        return any(ldlf_holds(node.body, trace, j) for j in ends)
    return all(ldlf_holds(node.body, trace, j) for j in ends)


def accepts(dfa, trace: list) -> bool:
    q = dfa.initial
    for letter in trace:
        q = dfa.step(q, letter)
    return q in dfa.accepting


# ====================================================================================================== random trees
def random_prop(rng: random.Random, depth: int):
    if depth == 0 or rng.random() < 0.35:
        return Const(rng.random() < 0.5) if rng.random() < 0.08 else Atom(rng.choice(ATOMS))
    op = rng.choice([Not, And, Or, Implies, Equiv])
    if op is Not:
        return Not(random_prop(rng, depth - 1))
    return op(random_prop(rng, depth - 1), random_prop(rng, depth - 1))


def random_ltlf(rng: random.Random, depth: int):
    if depth == 0 or rng.random() < 0.2:
        return random_prop(rng, 1)
    op = rng.choice([Not, And, Or, Implies, Equiv, Next, WeakNext, Eventually, Always, Until, Release])
    if op in (Not, Next, WeakNext, Eventually, Always):
        return op(random_ltlf(rng, depth - 1))
    return op(random_ltlf(rng, depth - 1), random_ltlf(rng, depth - 1))


def random_regex(rng: random.Random, depth: int):
    if depth == 0 or rng.random() < 0.3:
        return random_prop(rng, 1)
    op = rng.choice([RegexTest, Union, Sequence, Star, Star])
    if op is RegexTest:
        return RegexTest(random_ldlf(rng, depth - 1))
    if op is Star:
        return Star(random_regex(rng, depth - 1))
    return op(random_regex(rng, depth - 1), random_regex(rng, depth - 1))


def random_ldlf(rng: random.Random, depth: int):
    if depth == 0 or rng.random() < 0.2:
        return rng.choice([TT(), FF(), End(), random_prop(rng, 1), random_prop(rng, 1)])
    op = rng.choice([Not, And, Or, Implies, Diamond, Diamond, Box, Box])
    if op is Not:
        return Not(random_ldlf(rng, depth - 1))
    if op in (Diamond, Box):
        return op(random_regex(rng, depth - 1), random_ldlf(rng, depth - 1))
    return op(random_ldlf(rng, depth - 1), random_ldlf(rng, depth - 1))


def random_trace(rng: random.Random, length: int) -> list:
    return [frozenset(a for a in ATOMS if rng.random() < 0.5) for _ in range(length)]


RANDOM = {"ltlf": random_ltlf, "ldlf": random_ldlf}


# ====================================================================================================== parser
def room(i: int):
    """The reference's regex of office room i, built by hand."""
    out, inside, closed, person, bip = Atom(f"out{i}"), Atom(f"in{i}"), Atom("closed"), Atom("person"), Atom("bip")
    talk = Union(Sequence(And(inside, Not(person)), Not(bip)), Sequence(And(inside, person), bip))
    visit = Sequence(Sequence(And(out, Not(closed)), Star(Not(inside))), talk)
    return Sequence(Star(Not(out)), Union(And(out, closed), visit))


def test_office_formula_parses_as_written():
    assert parse(OFFICE_FORMULA, "ldlf") == Diamond(room(1), Diamond(room(2), End()))
    assert parse("<!p*>end", "ldlf") == Diamond(Star(Not(Atom("p"))), End())  # !p* means (!p)*
    assert parse(reach_formula("G"), "ldlf") == Diamond(Sequence(Star(Not(Atom("gray"))), Atom("gray")), End())


@pytest.mark.parametrize("logic, text, tree", [
    ("ltlf", "F a U b", Until(Eventually(Atom("a")), Atom("b"))),
    ("ltlf", "a U b U c", Until(Atom("a"), Until(Atom("b"), Atom("c")))),
    ("ltlf", "a -> b -> c", Implies(Atom("a"), Implies(Atom("b"), Atom("c")))),
    ("ltlf", "a & b | c <-> !X WX G c", Equiv(Or(And(Atom("a"), Atom("b")), Atom("c")),
                                              Not(Next(WeakNext(Always(Atom("c"))))))),
    ("ltlf", "Fa", Atom("Fa")),  # operators are whole words
    ("ldlf", "<a & b*; c?>tt", Diamond(Sequence(Star(And(Atom("a"), Atom("b"))), RegexTest(Atom("c"))), TT())),
    ("ldlf", "[a + b; c]ff | end", Or(Box(Union(Atom("a"), Sequence(Atom("b"), Atom("c"))), FF()), End())),
    ("ldlf", "<<a>tt?>X", Diamond(RegexTest(Diamond(Atom("a"), TT())), Atom("X"))),  # X is an atom in LDLf
])
def test_precedence(logic, text, tree):
    assert parse(text, logic) == tree
    assert parse(format_formula(tree, logic), logic) == tree


@pytest.mark.parametrize("logic", ["ltlf", "ldlf"])
def test_round_trip_random(logic):
    rng = random.Random(1)
    for _ in range(300):
        tree = RANDOM[logic](rng, 4)
        text = format_formula(tree, logic)
        assert parse(text, logic) == tree, text
        assert format_formula(parse(text, logic), logic) == text


@pytest.mark.parametrize("logic, text, message", [
    ("ldlf", "<a; b>", "position 7: expected an atom, tt, ff, end, true, false, '(', '!', '<' or '[', "
                       "got the end of the formula"),
    ("ldlf", "<a; b tt", "position 7: expected '>', got 'tt'"),
    ("ldlf", "a; b", "position 2: expected a formula, got a regular expression (use <ρ>φ or [ρ]φ)"),
    ("ldlf", "<<a>tt>end", "position 2: a formula inside a regular expression must be a test: write (φ)?"),
    ("ldlf", "<a>tt)", "position 6: expected an operator or the end of the formula, got ')'"),
    ("ltlf", "F (a & b", "position 9: expected ')', got the end of the formula"),
    ("ltlf", "a ^ b", "position 3: unexpected character '^'"),
    ("ltlf", "a U", "position 4: expected an atom, true, false, '(' or a prefix operator (! X WX F G), "
                    "got the end of the formula"),
    ("ltlf", "G U a", "position 3: expected an atom"),
])
def test_parse_errors(logic, text, message):
    with pytest.raises(FormulaError) as err:
        parse(text, logic)
    assert str(err.value).startswith(message)


# ====================================================================================================== compiler
@pytest.mark.parametrize("logic", ["ltlf", "ldlf"])
def test_dfa_agrees_with_semantics(logic):
    """Random formulas over 3 atoms, random nonempty traces: the DFA accepts iff the formula holds."""
    rng = random.Random(7)
    holds = ltlf_holds if logic == "ltlf" else ldlf_holds
    checked = 0
    for _ in range(150):
        tree = RANDOM[logic](rng, 4)
        dfa = compile_tree(tree, logic)
        for _ in range(30):
            trace = random_trace(rng, rng.randint(1, 6))
            assert accepts(dfa, trace) == holds(tree, trace), (format_formula(tree, logic), trace)
            checked += 1
        assert dfa.initial not in dfa.accepting  # the empty trace is never accepted
    assert checked == 4500


def distinguishable_pairs(dfa) -> set:
    """Table filling: the pairs of states some word tells apart (written here, independent of the compiler)."""
    n, width = dfa.n_states, len(dfa.delta[0])
    marked = {(p, q) for p in range(n) for q in range(n) if (p in dfa.accepting) != (q in dfa.accepting)}
    changed = True
    while changed:
        changed = False
        for p, q in itertools.product(range(n), repeat=2):
            if (p, q) not in marked and any((dfa.delta[p][k], dfa.delta[q][k]) in marked for k in range(width)):
                marked.add((p, q))
                changed = True
    return marked


def check_canonical_minimal(dfa):
    n = dfa.n_states
    assert all((p, q) in distinguishable_pairs(dfa) for p in range(n) for q in range(n) if p != q)  # minimal
    order, queue = {dfa.initial: 0}, [dfa.initial]  # breadth first from 0, successors by interpretation
    for q in queue:
        for t in dfa.delta[q]:
            if t not in order:
                order[t] = len(order)
                queue.append(t)
    assert dfa.initial == 0 and order == {q: q for q in range(n)}
    sinks = [q for q in range(n) if q not in dfa.accepting and set(dfa.delta[q]) == {q}]
    assert sinks == ([dfa.sink] if dfa.sink is not None else [])


def test_minimal_and_canonical():
    rng = random.Random(3)
    for logic in ("ltlf", "ldlf"):
        for _ in range(60):
            check_canonical_minimal(compile_tree(RANDOM[logic](rng, 4), logic))
    check_canonical_minimal(compile_formula(OFFICE_FORMULA, "ldlf"))


def test_office_formula_is_the_hand_coded_office():
    """Same language (explored on the pair automaton, not through DFA.isomorphism) and same number of states."""
    compiled, hand = compile_formula(OFFICE_FORMULA, "ldlf"), OfficeTask().dfa
    assert (compiled.n_states, len(compiled.accepting), compiled.sink is not None) == (10, 1, True)
    assert compiled.n_states == hand.n_states and compiled.atoms == hand.atoms
    seen, queue = {(compiled.initial, hand.initial)}, [(compiled.initial, hand.initial)]
    for p, q in queue:
        assert (p in compiled.accepting) == (q in hand.accepting)
        for k in range(1 << len(compiled.atoms)):
            pair = (compiled.delta[p][k], hand.delta[q][k])
            if pair not in seen:
                seen.add(pair)
                queue.append(pair)
    assert len({p for p, _ in seen}) == len({q for _, q in seen}) == len(seen) == 10  # a bijection


def test_reach_formula_numbering_is_the_hand_coded_one():
    dfa = compile_formula(reach_formula("y"), "ldlf")
    assert (dfa.atoms, dfa.delta, dfa.initial, dfa.accepting, dfa.sink) == (
        ("yellow",), ((0, 1), (2, 2), (2, 2)), 0, frozenset({1}), 2)


@pytest.mark.parametrize("logic, text, states, accepting, sink", [
    ("ltlf", "G !a", 3, 1, True),  # the start is its own state: the empty trace is not accepted
    ("ltlf", "F a", 2, 1, False),
    ("ltlf", "a U b", 3, 1, True),
    ("ldlf", "<true*>end", 2, 1, False),  # every nonempty trace
    ("ldlf", "ff", 1, 0, True),
])
def test_small_automata(logic, text, states, accepting, sink):
    dfa = compile_formula(text, logic)
    assert (dfa.n_states, len(dfa.accepting), dfa.sink is not None) == (states, accepting, sink)


# ====================================================================================================== automaton CLI
def run_cli(tmp_path, *args):
    return subprocess.run([sys.executable, "-m", "multinav", "automaton", *args], cwd=tmp_path,
                          capture_output=True, text=True)


def test_automaton_json(tmp_path):
    done = run_cli(tmp_path, "--formula", "F(blue & F red) & G !yellow", "--logic", "ltlf", "--fluents", "rooms",
                   "--map", "rooms8", "--json")
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert set(out) == {"atoms", "states", "initial", "accepting", "delta"}
    assert out["atoms"] == ["blue", "red", "yellow"] and out["initial"] == 0
    blue, red, yellow = (1 << j for j in range(3))
    q = 0
    for k in (0, blue, 0, red):  # nothing, blue, nothing, red: accepted
        q = out["delta"][q][k]
    assert q in out["accepting"] and out["states"] == len(out["delta"]) == 4
    assert out["delta"][q][yellow] not in out["accepting"]  # yellow afterwards breaks G !yellow


def test_automaton_office_text_and_dot(tmp_path):
    done = run_cli(tmp_path, "--formula", OFFICE_FORMULA, "--logic", "ldlf", "--fluents", "office")
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert "states: 10, initial: q0, accepting: qA, sink: qS" in lines  # the paper's numbering and names
    assert "q0 →: !out1 → q0; !closed & out1 → q1; closed & out1 → q4" in lines
    dot = run_cli(tmp_path, "--formula", "<a; b>end", "--logic", "ldlf", "--dot")
    assert dot.returncode == 0 and dot.stdout.startswith("digraph automaton {") and "doublecircle" in dot.stdout


@pytest.mark.parametrize("args, error", [
    (["--formula", "<a; b", "--logic", "ldlf"], "error: --formula: position 6: expected '>'"),
    (["--formula", "F purple", "--logic", "ltlf", "--fluents", "rooms", "--map", "rooms8"],
     "error: --formula: atom 'purple' is not a fluent of rooms"),
    (["--formula", "F a", "--logic", "ctl"], "error: multinav automaton: argument --logic: invalid choice"),
])
def test_automaton_errors(tmp_path, args, error):
    done = run_cli(tmp_path, *args)
    assert done.returncode == 2 and done.stdout == ""
    assert done.stderr.startswith(error) and len(done.stderr.splitlines()) == 1, done.stderr


# ====================================================================================================== flloat
def flloat_text(node) -> str:
    """Fully parenthesised LTLf for flloat, whose precedence of U, R and -> differs from ours."""
    if isinstance(node, Atom):
        return node.name
    if isinstance(node, Const):
        return "true" if node.value else "false"
    prefix = {Not: "!", Next: "X", WeakNext: "WX", Eventually: "F", Always: "G"}
    if type(node) in prefix:
        return f"{prefix[type(node)]}({flloat_text(node.arg)})"
    symbol = {And: "&", Or: "|", Implies: "->", Equiv: "<->", Until: "U", Release: "R"}[type(node)]
    return f"({flloat_text(node.left)}) {symbol} ({flloat_text(node.right)})"


def test_flloat_cross_check():
    """flloat (an independent LTLf implementation, a test dependency): its truth agrees with our automata on 100
    random formulas × 20 nonempty traces."""
    from flloat.parser.ltlf import LTLfParser

    parser = LTLfParser()
    rng = random.Random(11)
    for _ in range(100):
        tree = random_ltlf(rng, 3)
        theirs = parser(flloat_text(tree))
        dfa = compile_tree(tree, "ltlf")
        for _ in range(20):
            trace = random_trace(rng, rng.randint(1, 5))
            assert accepts(dfa, trace) == theirs.truth([{a: a in s for a in ATOMS} for s in trace], 0), \
                (flloat_text(tree), trace)


def test_formulas_at_the_depth_limit_compile_from_a_deep_stack():
    """Nesting and chains up to MAX_DEPTH compile, also from a caller already deep in its stack (a Tune trial)."""
    from multinav.envs.logic import MAX_DEPTH, compile_formula

    n = MAX_DEPTH - 2
    formulas = [("(" * n + "yellow" + ")" * n, "ltlf"), ("!" * n + "yellow", "ltlf"),
                (" -> ".join(["yellow"] * n), "ltlf"), (" & ".join(["F yellow"] * n), "ltlf"),
                ("<true>" * n + "end", "ldlf"), ("<" + ";".join(["true"] * n) + ">end", "ldlf")]

    def deep(k: int) -> list:
        return deep(k - 1) if k else [len(compile_formula(text, logic).delta) for text, logic in formulas]

    assert deep(600) == [3, 3, 2, 2, n + 2, n + 2]
