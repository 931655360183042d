"""Tasks as temporal-logic formulas: LTLf and LDLf over finite traces, compiled to minimal DFAs in pure Python.

## Syntax

Atoms are identifiers (``[A-Za-z_][A-Za-z0-9_]*``) other than the keywords of the logic. Operators, loosest first:

* **LTLf**: ``<->``, ``->`` (right associative), ``|``, ``&``, ``U`` and ``R`` (binary, right associative), then the
  prefix operators ``!``, ``X`` (strong next), ``WX`` (weak next), ``F``, ``G``; ``true``, ``false``, parentheses.
  So ``F a U b`` is ``(F a) U b``. Keywords: ``true false X WX F G U R``.
* **LDLf**, as the reference writes it: ``+`` (regex union), ``;`` (regex sequence), the postfix ``*`` (star) and
  ``?`` (test), ``<->``, ``->``, ``|``, ``&``, then the prefix ``!``, ``<ρ>φ``, ``[ρ]φ``; ``tt``, ``ff``, ``end``
  (= ``[true]ff``), ``true``, ``false``, parentheses. A propositional formula inside a regular expression consumes
  one step; postfix operators apply to the whole propositional formula before them, so ``!p*`` is ``(!p)*`` and
  ``a & b*`` is ``(a & b)*``; a formula in a regular expression needs a test, ``φ?``. A propositional formula used
  as a formula means ``<φ>tt`` (Lydia's convention: ``a`` holds if there is a step and ``a`` holds at it).
  Keywords: ``tt ff end true false``.

## Semantics and automata

The automaton of a formula accepts exactly the **nonempty** traces (sequences of interpretations, sets of atoms)
that satisfy it: LTLf with its usual semantics on nonempty finite traces; LDLf as in De Giacomo & Vardi (2013) and
Lydia, with ``end`` holding on the empty suffix, so ``<ρ>end`` accepts exactly the traces of ρ. The empty trace is
never accepted: the product reads one interpretation per step and rewards the step that enters an accepting state.

:func:`compile_formula` builds the DFA by derivatives (progression): a state is the obligation on the rest of the
trace, a positive Boolean combination of LDLf formulas in negation normal form kept as a minimal DNF (LTLf is
translated to LDLf first), with the star rule of De Giacomo & Vardi (``F``/``T`` markers) so that loops through tests
alone terminate. The reachable states are minimised (Moore's partition refinement) and renumbered canonically:
initial state 0, then breadth first, successors in interpretation order. The automaton is complete over the
``2^n`` interpretations of its n atoms (``delta[q][k]``, bit j of k is ``atoms[j]``, atoms sorted), with the
failure sink (a rejecting state that loops on everything) explicit.
"""

from __future__ import annotations

import re
import sys
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import lru_cache
from multinav.envs.automaton import DFA

LOGICS = ("ltlf", "ldlf")
#: The automaton reads all 2^n interpretations of its n atoms: beyond this many atoms the table is too large.
MAX_ATOMS = 12
#: Deepest nesting (parentheses, prefix operators, modalities, right-associative chains) and deepest syntax tree
#: (each operator of a chain one level) of a formula: parsing and compiling recurse along them.
MAX_DEPTH = 200


class FormulaError(ValueError):
    """A formula that does not parse or type-check; ``str(err)`` is ``position <p>: <what>`` (p counts from 1)."""

    def __init__(self, position: int, what: str):
        super().__init__(f"position {position}: {what}")
        self.position, self.what = position, what


# ====================================================================================================== syntax tree
@dataclass(frozen=True)
class Node:
    """A node of a parsed formula; ``pos`` (0-based offset in the text) is for error messages, not for equality."""

    pos: int = field(default=0, compare=False, repr=False, kw_only=True)


@dataclass(frozen=True)
class Atom(Node):
    """A proposition: a fluent's name (a colour, ``door``, ``person``, ...)."""

    name: str


@dataclass(frozen=True)
class Const(Node):
    """``true`` / ``false``: propositional constants (in LDLf, as a formula, ``true`` means ``<true>tt``)."""

    value: bool


class TT(Node):
    """LDLf ``tt``: holds on every trace, empty or not."""


class FF(Node):
    """LDLf ``ff``."""


class End(Node):
    """LDLf ``end`` = ``[true]ff``: the trace has ended."""


@dataclass(frozen=True)
class Unary(Node):
    """An operator of one argument; the subclass says which (``Not``, ``Next``, ``Eventually``, ``Star``, ...) and
    the functions of this module dispatch on it."""

    arg: Node


@dataclass(frozen=True)
class Binary(Node):
    """An operator of two arguments; the subclass says which (``And``, ``Until``, ``Sequence``, ...) and the
    functions of this module dispatch on it."""

    left: Node
    right: Node


@dataclass(frozen=True)
class Modal(Node):
    regex: Node
    body: Node


# Operators: subclasses share their parent's fields; equality also compares the class.
class Not(Unary):
    """``!φ``."""


class And(Binary):
    """``φ & ψ``."""


class Or(Binary):
    """``φ | ψ``."""


class Implies(Binary):
    """``φ -> ψ`` (right associative)."""


class Equiv(Binary):
    """``φ <-> ψ``."""


class Next(Unary):
    """LTLf ``X φ``: there is a next step and φ holds there."""


class WeakNext(Unary):
    """LTLf ``WX φ``: if there is a next step, φ holds there."""


class Eventually(Unary):
    """LTLf ``F φ``."""


class Always(Unary):
    """LTLf ``G φ``."""


class Until(Binary):
    """LTLf ``φ U ψ``."""


class Release(Binary):
    """LTLf ``φ R ψ``."""


class Diamond(Modal):
    """LDLf ``<ρ>φ``: some prefix of the rest matches ρ and φ holds after it."""


class Box(Modal):
    """LDLf ``[ρ]φ``: after every prefix of the rest that matches ρ, φ holds."""


@dataclass(frozen=True)
class Test(Node):
    """Regex ``φ?``: consumes nothing, matches where φ holds."""

    formula: Node


class Union(Binary):
    """Regex ``ρ + σ``."""


class Sequence(Binary):
    """Regex ``ρ; σ``."""


class Star(Unary):
    """Regex ``ρ*``."""


BOOLEAN = (Not, And, Or, Implies, Equiv)
REGEX = (Test, Union, Sequence, Star)


def is_propositional(node: Node) -> bool:
    """Atoms and constants under ``! & | -> <->`` only."""
    if isinstance(node, (Atom, Const)):
        return True
    if isinstance(node, Not):
        return is_propositional(node.arg)
    if isinstance(node, BOOLEAN):
        return is_propositional(node.left) and is_propositional(node.right)
    return False


def atoms_of(node: Node) -> tuple[str, ...]:
    """The atoms of a formula, sorted (the order of the automaton's interpretation bits)."""
    found: set[str] = set()

    def visit(n: Node) -> None:
        if isinstance(n, Atom):
            found.add(n.name)
        for value in vars(n).values():
            if isinstance(value, Node):
                visit(value)
    visit(node)
    return tuple(sorted(found))


# ====================================================================================================== parser
_TOKEN = re.compile(r"\s*(?:(?P<name>[A-Za-z_][A-Za-z0-9_]*)|(?P<op><->|->|[<>\[\]()!&|+;*?])|(?P<bad>\S))")
KEYWORDS = {"ltlf": {"true", "false", "X", "WX", "F", "G", "U", "R"}, "ldlf": {"true", "false", "tt", "ff", "end"}}


def _tokens(text: str) -> list[tuple[str, int]]:
    """(token, offset) pairs, ending with ("", len(text))."""
    tokens, offset = [], 0
    while True:
        match = _TOKEN.match(text, offset)
        if match is None:  # only whitespace left
            break
        if match.group("bad") is not None:
            raise FormulaError(match.start("bad") + 1, f"unexpected character {match.group('bad')!r}")
        kind = "name" if match.group("name") is not None else "op"
        tokens.append((match.group(kind), match.start(kind)))
        offset = match.end()
    tokens.append(("", len(text)))
    return tokens


class _Parser:
    def __init__(self, text: str, logic: str):
        if logic not in LOGICS:
            raise ValueError(f"logic must be one of {list(LOGICS)}, got {logic!r}")
        self.tokens, self.i, self.logic, self.depth = _tokens(text), 0, logic, 0
        self.keywords = KEYWORDS[logic]

    # ---------------------------------------------------------------- tokens
    @property
    def peek(self) -> str:
        return self.tokens[self.i][0]

    @property
    def pos(self) -> int:
        return self.tokens[self.i][1]

    def take(self) -> tuple[str, int]:
        token = self.tokens[self.i]
        self.i += 1
        return token

    def fail(self, expected: str):
        got = f"{self.peek!r}" if self.peek else "the end of the formula"
        raise FormulaError(self.pos + 1, f"expected {expected}, got {got}")

    def expect(self, token: str) -> None:
        if self.peek != token:
            self.fail(f"{token!r}")
        self.take()

    def parse(self) -> Node:
        node = self.ldlf_union() if self.logic == "ldlf" else self.ltlf_equiv()
        if self.peek:
            self.fail("an operator or the end of the formula")
        return self.as_formula(node) if self.logic == "ldlf" else node

    # ---------------------------------------------------------------- LTLf
    def ltlf_binary(self, ops: dict[str, type], operand, right_assoc: bool = False) -> Node:
        left = operand()
        while self.peek in ops:
            token, pos = self.take()
            right = self.nested(lambda: self.ltlf_binary(ops, operand, right_assoc)) if right_assoc else operand()
            left = ops[token](left, right, pos=pos)
            if right_assoc:
                break
        return left

    def ltlf_equiv(self) -> Node:
        return self.ltlf_binary({"<->": Equiv}, self.ltlf_implies)

    def ltlf_implies(self) -> Node:
        return self.ltlf_binary({"->": Implies}, self.ltlf_or, right_assoc=True)

    def ltlf_or(self) -> Node:
        return self.ltlf_binary({"|": Or}, self.ltlf_and)

    def ltlf_and(self) -> Node:
        return self.ltlf_binary({"&": And}, self.ltlf_until)

    def ltlf_until(self) -> Node:
        return self.ltlf_binary({"U": Until, "R": Release}, self.ltlf_unary, right_assoc=True)

    def nested(self, parse_level) -> Node:
        """``parse_level()`` one nesting level deeper: every recursion of the grammar goes through here."""
        if self.depth == MAX_DEPTH:
            raise FormulaError(self.pos + 1, f"nested more than {MAX_DEPTH} levels deep (parentheses, prefix operators, "
                                             "modalities, chains of -> U R)")
        self.depth += 1
        try:
            return parse_level()
        finally:
            self.depth -= 1

    def ltlf_unary(self) -> Node:
        return self.nested(self._ltlf_unary)

    def _ltlf_unary(self) -> Node:
        unary = {"!": Not, "X": Next, "WX": WeakNext, "F": Eventually, "G": Always}
        if self.peek in unary:
            token, pos = self.take()
            return unary[token](self.ltlf_unary(), pos=pos)
        token, pos = self.peek, self.pos
        if token == "(":
            self.take()
            node = self.ltlf_equiv()
            self.expect(")")
            return node
        if token in ("true", "false"):
            self.take()
            return Const(token == "true", pos=pos)
        if token and (token[0].isalpha() or token[0] == "_"):
            if token in self.keywords:
                self.fail("an atom, true, false, '(' or a prefix operator (! X WX F G)")
            self.take()
            return Atom(token, pos=pos)
        self.fail("an atom, true, false, '(' or a prefix operator (! X WX F G)")

    # ---------------------------------------------------------------- LDLf (one grammar for formulas and regexes)
    def as_formula(self, node: Node) -> Node:
        if isinstance(node, REGEX):
            raise FormulaError(node.pos + 1, "expected a formula, got a regular expression (use <ρ>φ or [ρ]φ)")
        return node

    def as_regex(self, node: Node) -> Node:
        if isinstance(node, REGEX) or is_propositional(node):
            return node
        raise FormulaError(node.pos + 1, "a formula inside a regular expression must be a test: write (φ)?")

    def ldlf_regex_binary(self, token: str, cls: type, operand) -> Node:
        left = operand()
        while self.peek == token:
            _, pos = self.take()
            left = cls(self.as_regex(left), self.as_regex(operand()), pos=pos)
        return left

    def ldlf_union(self) -> Node:
        return self.ldlf_regex_binary("+", Union, self.ldlf_sequence)

    def ldlf_sequence(self) -> Node:
        return self.ldlf_regex_binary(";", Sequence, self.ldlf_postfix)

    def ldlf_postfix(self) -> Node:
        node = self.ldlf_bool(0)
        while self.peek in ("*", "?"):
            token, pos = self.take()
            node = Star(self.as_regex(node), pos=pos) if token == "*" else Test(self.as_formula(node), pos=pos)
        return node

    _BOOL_LEVELS = ({"<->": Equiv}, {"->": Implies}, {"|": Or}, {"&": And})

    def ldlf_bool(self, level: int) -> Node:
        if level == len(self._BOOL_LEVELS):
            return self.ldlf_prefix()
        ops = self._BOOL_LEVELS[level]
        left = self.ldlf_bool(level + 1)
        while self.peek in ops:
            token, pos = self.take()
            right_assoc = token == "->"
            right = self.nested(lambda: self.ldlf_bool(level)) if right_assoc else self.ldlf_bool(level + 1)
            left = ops[token](self.as_formula(left), self.as_formula(right), pos=pos)
            if right_assoc:
                break
        return left

    def ldlf_prefix(self) -> Node:
        return self.nested(self._ldlf_prefix)

    def _ldlf_prefix(self) -> Node:
        token, pos = self.peek, self.pos
        if token == "!":
            self.take()
            return Not(self.as_formula(self.ldlf_prefix()), pos=pos)
        if token in ("<", "["):
            self.take()
            regex = self.as_regex(self.ldlf_union())
            self.expect(">" if token == "<" else "]")
            body = self.as_formula(self.ldlf_prefix())
            return (Diamond if token == "<" else Box)(regex, body, pos=pos)
        if token == "(":
            self.take()
            node = self.ldlf_union()
            self.expect(")")
            return node
        constants = {"true": Const(True, pos=pos), "false": Const(False, pos=pos), "tt": TT(pos=pos),
                     "ff": FF(pos=pos), "end": End(pos=pos)}
        if token in constants:
            self.take()
            return constants[token]
        if token and (token[0].isalpha() or token[0] == "_"):
            self.take()
            return Atom(token, pos=pos)
        self.fail("an atom, tt, ff, end, true, false, '(', '!', '<' or '['")


def parse(text: str, logic: str) -> Node:
    """The syntax tree of an LTLf or LDLf formula; :class:`FormulaError` (position, what was expected) otherwise."""
    with _deep_recursion():
        tree = _Parser(text, logic).parse()
    depth = _depth(tree)
    if depth > MAX_DEPTH:
        raise FormulaError(1, f"a syntax tree {depth} operators deep, at most {MAX_DEPTH}: write it with fewer "
                              "nested or chained operators")
    return tree


def _depth(tree: Node) -> int:
    """Height of a syntax tree, without recursion (the tree may be too deep for it)."""
    deepest, stack = 0, [(tree, 1)]
    while stack:
        node, depth = stack.pop()
        deepest = max(deepest, depth)
        stack.extend((child, depth + 1) for child in vars(node).values() if isinstance(child, Node))
    return deepest


@contextmanager
def _deep_recursion():
    """Room for the recursive descent over a formula of :data:`MAX_DEPTH` levels (a dozen frames per level at most),
    wherever the caller's stack already is (e.g. inside a Tune trial)."""
    limit, depth, frame = sys.getrecursionlimit(), 0, sys._getframe()
    while frame is not None:
        depth, frame = depth + 1, frame.f_back
    sys.setrecursionlimit(max(limit, depth + 16 * MAX_DEPTH))
    try:
        yield
    finally:
        sys.setrecursionlimit(limit)


# ====================================================================================================== printer
# Binding strength (higher binds tighter) of each operator in the printer; it mirrors the parsers above.
_LDLF_LEVEL = {Union: 1, Sequence: 2, Star: 3, Test: 3, Equiv: 4, Implies: 5, Or: 6, And: 7,
               Not: 8, Diamond: 8, Box: 8}
_LTLF_LEVEL = {Equiv: 1, Implies: 2, Or: 3, And: 4, Until: 5, Release: 5,
               Not: 6, Next: 6, WeakNext: 6, Eventually: 6, Always: 6}
_SYMBOL = {Union: "+", Sequence: ";", Equiv: "<->", Implies: "->", Or: "|", And: "&", Until: "U", Release: "R"}
_PREFIX = {Not: "!", Next: "X ", WeakNext: "WX ", Eventually: "F ", Always: "G "}
_RIGHT_ASSOC = (Implies, Until, Release)


def format_formula(node: Node, logic: str) -> str:
    """Text that :func:`parse` reads back to the same tree, with the fewest parentheses (and a few for reading)."""
    levels = _LDLF_LEVEL if logic == "ldlf" else _LTLF_LEVEL
    top = 99

    def level(n: Node) -> int:
        return levels.get(type(n), top)

    def sub(n: Node, minimum: int) -> str:
        text = show(n)
        return f"({text})" if level(n) < minimum else text

    def show(n: Node) -> str:
        if isinstance(n, Atom):
            return n.name
        if isinstance(n, Const):
            return "true" if n.value else "false"
        if isinstance(n, (TT, FF, End)):
            return {TT: "tt", FF: "ff", End: "end"}[type(n)]
        own = level(n)
        if type(n) in _SYMBOL:
            left_min, right_min = (own + 1, own) if isinstance(n, _RIGHT_ASSOC) else (own, own + 1)
            space = "" if isinstance(n, Sequence) else " "  # a; b as the reference writes it
            return f"{sub(n.left, left_min)}{space}{_SYMBOL[type(n)]} {sub(n.right, right_min)}"
        if type(n) in _PREFIX:
            return f"{_PREFIX[type(n)]}{sub(n.arg, own)}"
        if isinstance(n, (Diamond, Box)):
            left, right = ("<", ">") if isinstance(n, Diamond) else ("[", "]")
            return f"{left}{show(n.regex)}{right}{sub(n.body, own)}"
        inner = n.arg if isinstance(n, Star) else n.formula
        # A binary Boolean operand of * or ? gets parentheses for reading: (a & b)*, not a & b*.
        minimum = _LDLF_LEVEL[Not] if isinstance(inner, BOOLEAN[1:]) else own + 1
        return f"{sub(inner, minimum)}{'*' if isinstance(n, Star) else '?'}"

    return show(node)


# ====================================================================================================== core NNF
# Internal formulas are tuples (hashable, compared by value), in negation normal form:
#   ("tt",) ("ff",) ("and", frozenset) ("or", frozenset) ("dia", regex, body) ("box", regex, body)
#   ("F", formula) ("T", formula): the markers of the star rule (a loop that consumed nothing fails / holds).
# Regexes: ("prop", truth table) ("test", formula) ("alt", frozenset) ("seq", r1, r2) ("star", r).
# A truth table is an int whose bit k is set iff interpretation k satisfies the propositional formula.
TT_, FF_ = ("tt",), ("ff",)


def _junction(tag: str, items) -> tuple:
    unit, zero = (TT_, FF_) if tag == "and" else (FF_, TT_)
    members: set = set()
    for item in items:
        if item == zero:
            return zero
        if item[0] == tag:
            members |= item[1]
        elif item != unit:
            members.add(item)
    if not members:
        return unit
    return next(iter(members)) if len(members) == 1 else (tag, frozenset(members))


def _and(*items) -> tuple:
    return _junction("and", items)


def _or(*items) -> tuple:
    return _junction("or", items)


class _Translator:
    """Syntax tree → core NNF (LDLf directly; LTLf through De Giacomo & Vardi's translation)."""

    def __init__(self, atoms: tuple[str, ...]):
        self.atoms = atoms
        self.n = 1 << len(atoms)
        self.all = (1 << self.n) - 1
        self.true = ("prop", self.all)
        self.end = ("box", self.true, FF_)
        self.not_end = ("dia", self.true, TT_)

    def table(self, node: Node) -> int:
        if isinstance(node, Atom):
            j = self.atoms.index(node.name)
            return sum(1 << k for k in range(self.n) if k >> j & 1)
        if isinstance(node, Const):
            return self.all if node.value else 0
        if isinstance(node, Not):
            return self.all ^ self.table(node.arg)
        a, b = self.table(node.left), self.table(node.right)
        return {And: a & b, Or: a | b, Implies: (self.all ^ a) | b, Equiv: self.all ^ (a ^ b)}[type(node)]

    def boolean(self, node: Node, neg: bool, rec) -> tuple:
        """The Boolean connectives, shared by both logics (``rec(node, neg)`` translates a child)."""
        if isinstance(node, Not):
            return rec(node.arg, not neg)
        a, b = node.left, node.right
        if isinstance(node, And):
            return _or(rec(a, True), rec(b, True)) if neg else _and(rec(a, False), rec(b, False))
        if isinstance(node, Or):
            return _and(rec(a, True), rec(b, True)) if neg else _or(rec(a, False), rec(b, False))
        if isinstance(node, Implies):
            return _and(rec(a, False), rec(b, True)) if neg else _or(rec(a, True), rec(b, False))
        same = _or(_and(rec(a, False), rec(b, False)), _and(rec(a, True), rec(b, True)))
        differ = _or(_and(rec(a, False), rec(b, True)), _and(rec(a, True), rec(b, False)))
        return differ if neg else same

    # ---------------------------------------------------------------- LDLf
    def ldlf(self, node: Node, neg: bool = False) -> tuple:
        if is_propositional(node):  # <φ>tt; its negation [φ]ff
            step = ("prop", self.table(node))
            return ("box", step, FF_) if neg else ("dia", step, TT_)
        if isinstance(node, (TT, FF)):
            return TT_ if isinstance(node, TT) != neg else FF_
        if isinstance(node, End):
            return self.not_end if neg else self.end
        if isinstance(node, BOOLEAN):
            return self.boolean(node, neg, self.ldlf)
        regex = self.regex(node.regex)
        diamond = isinstance(node, Diamond) != neg
        return ("dia" if diamond else "box", regex, self.ldlf(node.body, neg))

    def regex(self, node: Node) -> tuple:
        if is_propositional(node):
            return ("prop", self.table(node))
        if isinstance(node, Test):
            return ("test", self.ldlf(node.formula))
        if isinstance(node, Star):
            return ("star", self.regex(node.arg))
        left, right = self.regex(node.left), self.regex(node.right)
        if isinstance(node, Sequence):
            return ("seq", left, right)
        members = set()
        for r in (left, right):
            members |= r[1] if r[0] == "alt" else {r}
        return ("alt", frozenset(members))

    # ---------------------------------------------------------------- LTLf
    def ltlf(self, node: Node, neg: bool = False) -> tuple:
        """LTLf at a position of a nonempty trace: every operator that moves on requires a next position."""
        if is_propositional(node):  # at a position of the trace, ¬<φ>tt ≡ <¬φ>tt
            table = self.table(node)
            return ("dia", ("prop", self.all ^ table if neg else table), TT_)
        if isinstance(node, BOOLEAN):
            return self.boolean(node, neg, self.ltlf)
        if isinstance(node, (Next, WeakNext)):
            strong = isinstance(node, Next) != neg  # ¬X φ = WX ¬φ
            arg = self.ltlf(node.arg, neg)
            return ("dia", self.true, _and(arg, self.not_end)) if strong else ("box", self.true, _or(arg, self.end))
        if isinstance(node, (Eventually, Always)):
            until = isinstance(node, Eventually) != neg  # F φ = true U φ; G φ = ¬F¬φ
            return self.until(None, node.arg, neg) if until else self.release(None, node.arg, neg)
        if isinstance(node, Until):
            return self.release(node.left, node.right, True) if neg else self.until(node.left, node.right, False)
        return self.until(node.left, node.right, True) if neg else self.release(node.left, node.right, False)

    def _loop(self, hold: Node | None, neg: bool) -> tuple:
        """(hold?; true)* with hold negated if ``neg`` (``None``: true*)."""
        if hold is None:
            return ("star", self.true)
        return ("star", ("seq", ("test", self.ltlf(hold, neg)), self.true))

    def until(self, hold: Node | None, goal: Node, neg: bool) -> tuple:
        """φ U ψ = <(φ?; true)*>(ψ ∧ ¬end), with φ and ψ negated if ``neg`` (¬φ U ¬ψ = ¬(φ R ψ))."""
        return ("dia", self._loop(hold, neg), _and(self.ltlf(goal, neg), self.not_end))

    def release(self, hold: Node | None, goal: Node, neg: bool) -> tuple:
        """φ R ψ = ¬(¬φ U ¬ψ) = [(¬φ?; true)*](ψ ∨ end), with φ, ψ negated if ``neg``."""
        return ("box", self._loop(hold, not neg), _or(self.ltlf(goal, neg), self.end))


# ====================================================================================================== derivatives
# A DNF is a frozenset of clauses, each a frozenset of "dia"/"box" formulas; TRUE = {∅}, FALSE = ∅.
TRUE_DNF: frozenset = frozenset({frozenset()})
FALSE_DNF: frozenset = frozenset()


def _minimal(clauses) -> frozenset:
    """Drop clauses that contain another (absorption), so equal obligations get equal DNFs more often."""
    ordered = sorted(set(clauses), key=len)
    kept: list[frozenset] = []
    for clause in ordered:
        if not any(k <= clause for k in kept):
            kept.append(clause)
    return frozenset(kept)


def _dnf_and(a: frozenset, b: frozenset) -> frozenset:
    if not a or not b:
        return FALSE_DNF
    return _minimal(x | y for x in a for y in b)


def _dnf_or(a: frozenset, b: frozenset) -> frozenset:
    return _minimal(a | b)


class _Derivatives:
    """δ(φ, k): the obligation on the rest of the trace after reading interpretation k, for core NNF formulas."""

    def __init__(self):
        self._delta: dict = {}
        self._strip: dict = {}
        self._end: dict = {}
        self._neg: dict = {}

    def negate(self, f: tuple) -> tuple:
        """NNF of ¬f (the formula of a test under a box)."""
        if f not in self._neg:
            tag = f[0]
            if tag in ("tt", "ff"):
                out = FF_ if tag == "tt" else TT_
            elif tag in ("and", "or"):
                out = (_or if tag == "and" else _and)(*(self.negate(g) for g in f[1]))
            else:
                out = ("box" if tag == "dia" else "dia", f[1], self.negate(f[2]))
            self._neg[f] = out
        return self._neg[f]

    def strip(self, f: tuple) -> tuple:
        """Remove the star markers: a step was consumed, so the loop made progress."""
        if f not in self._strip:
            tag = f[0]
            if tag in ("F", "T"):
                out = self.strip(f[1])
            elif tag in ("and", "or"):
                out = _junction(tag, (self.strip(g) for g in f[1]))
            elif tag in ("dia", "box"):
                out = (tag, f[1], self.strip(f[2]))
            else:
                out = f
            self._strip[f] = out
        return self._strip[f]

    def states(self, f: tuple) -> frozenset:
        """The DNF of a marker-free formula over its "dia"/"box" members (the automaton state it is)."""
        tag = f[0]
        if tag == "tt":
            return TRUE_DNF
        if tag == "ff":
            return FALSE_DNF
        if tag in ("and", "or"):
            combine, out = (_dnf_and, TRUE_DNF) if tag == "and" else (_dnf_or, FALSE_DNF)
            for g in f[1]:
                out = combine(out, self.states(g))
            return out
        return frozenset({frozenset({f})})

    def delta(self, f: tuple, k: int) -> frozenset:
        key = (f, k)
        if key in self._delta:
            return self._delta[key]
        tag = f[0]
        if tag in ("tt", "T"):
            out = TRUE_DNF
        elif tag in ("ff", "F"):
            out = FALSE_DNF
        elif tag in ("and", "or"):
            combine, out = (_dnf_and, TRUE_DNF) if tag == "and" else (_dnf_or, FALSE_DNF)
            for g in f[1]:
                out = combine(out, self.delta(g, k))
        else:
            out = self._modal(tag == "dia", f, k)
        self._delta[key] = out
        return out

    def _modal(self, diamond: bool, f: tuple, k: int) -> frozenset:
        _, regex, body = f
        tag = regex[0]
        combine = _dnf_or if diamond else _dnf_and
        if tag == "prop":
            if regex[1] >> k & 1:
                return self.states(self.strip(body))
            return FALSE_DNF if diamond else TRUE_DNF
        if tag == "test":
            test = regex[1] if diamond else self.negate(regex[1])
            return (_dnf_and if diamond else _dnf_or)(self.delta(test, k), self.delta(body, k))
        if tag == "alt":
            out = FALSE_DNF if diamond else TRUE_DNF
            for r in regex[1]:
                out = combine(out, self.delta((f[0], r, body), k))
            return out
        if tag == "seq":
            return self.delta((f[0], regex[1], (f[0], regex[2], body)), k)
        # star: <ρ*>φ = φ ∨ <ρ>F(<ρ*>φ);  [ρ*]φ = φ ∧ [ρ]T([ρ*]φ)
        marker = ("F" if diamond else "T", f)
        return combine(self.delta(body, k), self.delta((f[0], regex[1], marker), k))

    def at_end(self, f: tuple) -> bool:
        """Whether f holds on the empty trace."""
        if f not in self._end:
            tag = f[0]
            if tag in ("tt", "T", "ff", "F"):
                out = tag in ("tt", "T")
            elif tag in ("and", "or"):
                out = (all if tag == "and" else any)(self.at_end(g) for g in f[1])
            else:
                diamond, regex, body = tag == "dia", f[1], f[2]
                rtag = regex[0]
                if rtag == "prop":
                    out = not diamond
                elif rtag == "test":
                    out = (self.at_end(regex[1]) and self.at_end(body) if diamond
                           else not self.at_end(regex[1]) or self.at_end(body))
                elif rtag == "alt":
                    out = (any if diamond else all)(self.at_end((tag, r, body)) for r in regex[1])
                elif rtag == "seq":
                    out = self.at_end((tag, regex[1], (tag, regex[2], body)))
                else:  # on the empty trace ρ* only relates the end to itself
                    out = self.at_end(body)
            self._end[f] = out
        return self._end[f]


# ====================================================================================================== automata
def _minimise(rows: list[list[int]], accepting: list[bool]) -> tuple[list[int], int]:
    """Moore's partition refinement: the class of every state and the number of classes."""
    cls = [int(a) for a in accepting]
    count = len(set(cls))
    while True:
        signatures: dict[tuple, int] = {}
        new = [signatures.setdefault((cls[q], *(cls[t] for t in row)), len(signatures)) for q, row in enumerate(rows)]
        if len(signatures) == count:
            return new, count
        cls, count = new, len(signatures)


def canonical(rows: list[list[int]], accepting: list[bool], initial: int, atoms: tuple[str, ...]) -> DFA:
    """The minimal DFA of a complete transition table, numbered breadth first from the initial state."""
    cls, count = _minimise(rows, accepting)
    quotient = [None] * count
    acc = [False] * count
    for q, row in enumerate(rows):
        quotient[cls[q]] = [cls[t] for t in row]
        acc[cls[q]] = accepting[q]
    order = {cls[initial]: 0}
    queue = [cls[initial]]
    for c in queue:
        for t in quotient[c]:
            if t not in order:
                order[t] = len(order)
                queue.append(t)
    delta = [None] * len(order)
    for c, i in order.items():
        delta[i] = tuple(order[t] for t in quotient[c])
    accepting_states = frozenset(i for c, i in order.items() if acc[c])
    sinks = [q for q, row in enumerate(delta) if q not in accepting_states and all(t == q for t in row)]
    return DFA(atoms=atoms, delta=tuple(delta), initial=0, accepting=accepting_states,
               sink=sinks[0] if sinks else None, state_names=tuple(f"q{i}" for i in range(len(delta))))


def compile_tree(tree: Node, logic: str) -> DFA:
    """The minimal DFA (canonical numbering) of a parsed formula: it accepts the nonempty traces satisfying it."""
    with _deep_recursion():
        return _compile_tree(tree, logic)


def _compile_tree(tree: Node, logic: str) -> DFA:
    atoms = atoms_of(tree)
    if len(atoms) > MAX_ATOMS:
        raise FormulaError(1, f"{len(atoms)} atoms, at most {MAX_ATOMS}: the automaton reads all 2^n "
                              "interpretations of its n atoms")
    translator = _Translator(atoms)
    core = translator.ldlf(tree) if logic == "ldlf" else translator.ltlf(tree)
    derivatives = _Derivatives()
    n = translator.n
    start = derivatives.states(core)
    # State 0 is the start before any step: never accepting (the empty trace is not a trace of the product), and
    # it moves like the formula's own obligation.
    index: dict = {}
    states: list = [None]
    rows: list[list[int]] = []
    accepting: list[bool] = [False]

    def number(dnf: frozenset) -> int:
        if dnf not in index:
            index[dnf] = len(states)
            states.append(dnf)
            accepting.append(any(all(derivatives.at_end(f) for f in clause) for clause in dnf))
        return index[dnf]

    def row(dnf: frozenset) -> list[int]:
        out = []
        for k in range(n):
            succ = FALSE_DNF
            for clause in dnf:
                conj = TRUE_DNF
                for f in clause:
                    conj = _dnf_and(conj, derivatives.delta(f, k))
                    if not conj:
                        break
                succ = _dnf_or(succ, conj)
            out.append(number(succ))
        return out

    rows.append(row(start))
    i = 1
    while i < len(states):
        rows.append(row(states[i]))
        i += 1
    return canonical(rows, accepting, 0, atoms)


@lru_cache(maxsize=64)
def compile_formula(text: str, logic: str) -> DFA:
    """Parse and compile an LTLf or LDLf formula (cached: every level and env of a run shares one compilation)."""
    return compile_tree(parse(text, logic), logic)


# ====================================================================================================== printing
def _implicants(atoms: tuple[str, ...], minterms: set[int]) -> list[tuple[int, int]]:
    """A small cover of ``minterms`` by prime implicants (value, care mask): Quine–McCluskey, then greedy cover."""
    n_bits = len(atoms)
    full = (1 << n_bits) - 1
    current = {(m, full) for m in minterms}
    primes: set[tuple[int, int]] = set()
    while current:
        merged, used = set(), set()
        items = sorted(current)
        for a in items:
            for j in range(n_bits):
                bit = 1 << j
                if a[1] & bit and not a[0] & bit:
                    b = (a[0] | bit, a[1])
                    if b in current:
                        merged.add((a[0], a[1] & ~bit))
                        used |= {a, b}
        primes |= current - used
        current = merged
    cover, left = [], set(minterms)
    while left:
        best = max(sorted(primes), key=lambda p: sum(1 for m in left if m & p[1] == p[0]))
        cover.append(best)
        left = {m for m in left if m & best[1] != best[0]}
    return cover


def guard_text(atoms: tuple[str, ...], interpretations: set[int]) -> str:
    """A readable propositional formula true exactly on ``interpretations`` (indices over ``atoms``)."""
    if len(interpretations) == 1 << len(atoms):
        return "true"
    if not interpretations:
        return "false"
    terms = []
    for value, mask in _implicants(atoms, interpretations):
        literals = [("" if value >> j & 1 else "!") + atom for j, atom in enumerate(atoms) if mask >> j & 1]
        terms.append(" & ".join(literals) or "true")
    return " | ".join(f"({t})" if " & " in t and len(terms) > 1 else t for t in terms)


def edges(dfa: DFA) -> list[list[tuple[int, str]]]:
    """Per state, its successors with the guard that leads there (ordered by successor)."""
    out = []
    for row in dfa.delta:
        targets: dict[int, set[int]] = {}
        for k, t in enumerate(row):
            targets.setdefault(t, set()).add(k)
        out.append([(t, guard_text(dfa.atoms, ks)) for t, ks in sorted(targets.items())])
    return out


def automaton_json(dfa: DFA) -> dict:
    """``{"atoms", "states", "initial", "accepting", "delta"}``: ``delta[q][k]``, bit j of k is ``atoms[j]``."""
    return {"atoms": list(dfa.atoms), "states": dfa.n_states, "initial": dfa.initial,
            "accepting": sorted(dfa.accepting), "delta": [list(row) for row in dfa.delta]}


def automaton_text(dfa: DFA) -> str:
    """States, initial, accepting, sink, and each state's guarded edges."""
    names = dfa.state_names
    lines = [f"atoms: {', '.join(dfa.atoms) or '(none)'}",
             f"states: {dfa.n_states}, initial: {names[dfa.initial]}, "
             f"accepting: {', '.join(names[q] for q in sorted(dfa.accepting)) or '(none)'}, "
             f"sink: {names[dfa.sink] if dfa.sink is not None else '(none)'}"]
    for q, out in enumerate(edges(dfa)):
        marks = "".join(m for m, on in (("→", q == dfa.initial), ("*", q in dfa.accepting),
                                         ("✗", q == dfa.sink)) if on)
        lines.append(f"{names[q]}{marks and ' ' + marks}: " + "; ".join(f"{g} → {names[t]}" for t, g in out))
    return "\n".join(lines)


def automaton_dot(dfa: DFA) -> str:
    """Graphviz source: accepting states double-circled, the initial one pointed at."""
    names = dfa.state_names
    lines = ["digraph automaton {", "  rankdir=LR;", '  start [shape=point, label=""];']
    for q in range(dfa.n_states):
        shape = "doublecircle" if q in dfa.accepting else "circle"
        lines.append(f'  {q} [shape={shape}, label="{names[q]}"];')
    lines.append(f"  start -> {dfa.initial};")
    for q, out in enumerate(edges(dfa)):
        for t, g in out:
            lines.append(f'  {q} -> {t} [label="{g}"];')
    lines.append("}")
    return "\n".join(lines)
