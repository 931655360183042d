"""The house's import graph, read from the source (every ``import`` of ``multinav.*``, function-level ones included):
modules import downwards only through the declared :data:`LAYERS`, with no cycle; and a function-level import of one
of ours is there only to keep a heavy dependency (Ray, torch, matplotlib, scipy, numba) out of start-up, never to
dodge a cycle."""

import ast
from fnmatch import fnmatch
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("ray", "torch", "matplotlib", "scipy", "numba")

#: The layers of the package, from the bottom up (README, "Layout", lists them so): a module imports modules of its
#: own layer or of layers below it, never above. Every module is in exactly one layer.
LAYERS = [
    ("foundation", ["multinav.errors", "multinav.interrupts"]),
    ("dynamics and tasks", ["multinav.envs.automaton", "multinav.envs.logic", "multinav.envs.maps",
                            "multinav.envs.model", "multinav.envs.fluents", "multinav.envs.tasks",
                            "multinav.envs.common", "multinav.envs.rendering", "multinav.envs.abstract_rooms",
                            "multinav.envs.grid_rooms", "multinav.envs.continuous_rooms", "multinav.envs.product"]),
    ("config", ["multinav.config", "multinav.environment"]),
    ("envs from config", ["multinav.envs", "multinav.envs.factory", "multinav.envs.registration"]),
    ("learning", ["multinav.levels", "multinav.evaluation", "multinav.metrics", "multinav.integrity",
                  "multinav.shaping", "multinav.mappings", "multinav.potential_quality", "multinav.tabular",
                  "multinav.tabular.common", "multinav.tabular.q_learning", "multinav.tabular.delayed_q",
                  "multinav.tabular.value_iteration", "multinav.tabular.runners", "multinav.rllib.per_state",
                  "multinav.rllib.replay", "multinav.rllib.seeds", "multinav.rllib.module", "multinav.rllib.learner",
                  "multinav.rllib.config", "multinav.rllib.checkpoints", "multinav.rllib.policy",
                  "multinav.rllib.level"]),
    ("runs", ["multinav.experiment", "multinav.run_record", "multinav.hierarchy", "multinav.run_potential",
              "multinav.run_store", "multinav.progress", "multinav.ray_session", "multinav.local_runs",
              "multinav.rllib", "multinav.rllib.algorithm", "multinav.rllib.batch", "multinav.runs",
              "multinav.tuning", "multinav.figures", "multinav.testing"]),
    ("commands", ["multinav", "multinav.__main__", "multinav.analysis", "multinav.arm_comparison",
                  "multinav.plots", "multinav.deep_plots", "multinav.plot_command", "multinav.reproduce",
                  "multinav.rllib.bench", "multinav.tabular.bench", "multinav.bench*"]),
]


def layer_of(module: str) -> int:
    found = [i for i, (_, patterns) in enumerate(LAYERS) for pattern in patterns if fnmatch(module, pattern)]
    assert len(found) == 1, f"{module} is in {len(found)} layers of tests/test_imports.py LAYERS (must be in one)"
    return found[0]


def upward(edges: dict[str, list[tuple[str, bool]]]) -> list[str]:
    """Every import of a module of a higher layer, as ``importer (layer) -> imported (layer)``."""
    return sorted(f"{name} ({LAYERS[layer_of(name)][0]}) -> {target} ({LAYERS[layer_of(target)][0]})"
                  for name, found in edges.items() for target, _ in found
                  if target in edges and layer_of(target) > layer_of(name))


def _modules() -> dict[str, Path]:
    found = {}
    for path in (ROOT / "multinav").rglob("*.py"):
        parts = path.relative_to(ROOT).with_suffix("").parts
        found[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return found


def _imports(modules: dict[str, Path]) -> dict[str, list[tuple[str, bool]]]:
    """module → [(imported multinav module, at function level)]; ``from pkg import sub`` is an import of ``pkg.sub``.
    Also every heavy third-party package a module imports at its top level, as (name, False)."""
    edges: dict[str, list[tuple[str, bool]]] = {}
    for name, path in modules.items():
        tree = ast.parse(path.read_text())
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        in_function = {id(node) for fn in ast.walk(tree) if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef))
                       for node in ast.walk(fn)}
        found = []
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    base = ".".join(package.split(".")[:len(package.split(".")) - node.level + 1] + [base]).strip(".")
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
            else:
                continue
            for target in targets:
                while target and target not in modules and target.split(".")[0] == "multinav":
                    target = target.rpartition(".")[0]
                if target in modules and target != name:
                    found.append((target, id(node) in in_function))
                elif target.split(".")[0] in HEAVY and id(node) not in in_function:
                    found.append((target.split(".")[0], False))
        edges[name] = found
    return edges


def _cycle(edges: dict[str, list[tuple[str, bool]]]) -> list[str] | None:
    state: dict[str, int] = {}
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for target, _ in edges.get(node, []):
            if target not in edges:
                continue
            if state.get(target) == 1:
                return path[path.index(target):] + [target]
            if target not in state and (found := visit(target)):
                return found
        path.pop()
        state[node] = 2
        return None

    for node in sorted(edges):
        if node not in state and (found := visit(node)):
            return found
    return None


def test_the_import_graph_has_no_cycle():
    edges = _imports(_modules())
    assert len(edges) > 40  # the whole package was read
    cycle = _cycle(edges)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_modules_import_downwards_through_the_layers():
    edges = _imports(_modules())
    assert upward(edges) == []


def test_an_upward_import_is_found():  # the check itself, on a graph with one (function-level counts too)
    edges = {"multinav.envs.maps": [("multinav.hierarchy", True)], "multinav.hierarchy": [("multinav.envs.maps",
                                                                                           False)]}
    assert upward(edges) == ["multinav.envs.maps (dynamics and tasks) -> multinav.hierarchy (runs)"]
    with pytest.raises(AssertionError, match="in 0 layers"):
        layer_of("multinav.new_module")


def test_a_cycle_is_found():  # the check itself, on a graph with one
    assert _cycle({"a": [("b", False)], "b": [("c", True)], "c": [("a", False)]}) == ["a", "b", "c", "a"]
    assert _cycle({"a": [("b", False)], "b": []}) is None


def test_function_level_imports_only_keep_heavy_packages_out_of_start_up():
    """A function-level import of one of our modules is allowed where that module brings in Ray, torch, matplotlib
    or scipy at its top level (directly or through ours), or in the CLI's entry module (each subcommand imports what
    it needs): anywhere else it could be a top-level import and would only hide the house's real shape."""
    modules = _modules()
    edges = _imports(modules)

    def heavy(name: str, seen: set[str]) -> bool:
        seen.add(name)
        for target, lazy in edges.get(name, []):
            if target in HEAVY or (not lazy and target in edges and target not in seen and heavy(target, seen)):
                return True
        return False

    pointless = sorted(f"{name} -> {target}" for name, found in edges.items() if name != "multinav.__main__"
                       for target, lazy in found if lazy and target in edges and not heavy(target, set()))
    assert not pointless, "function-level imports that could be top-level: " + ", ".join(pointless)
