"""Command line: ``python -m multinav {train,test,plot,reproduce,tune,bench,automaton} ...`` (``--help`` on each).

Bad input (config, map, path, flag) prints one line ``error: <where>: <what>`` and exits with 2, writing nothing.
Each command imports what it runs inside its function, so that ``--help`` and a one-line error load no Ray, torch
or numba.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")  # the nets and tables here are tiny: threads only add overhead

from multinav import interrupts  # noqa: E402
from multinav.environment import check_environment  # noqa: E402
from multinav.config import (INT64_LIMIT, MAX_EVALUATION_EPISODES, ConfigError,  # noqa: E402
                             check_writable_dir)

EXIT_BAD_INPUT = 2


class _Parser(argparse.ArgumentParser):
    """argparse with the project's one-line error format."""

    def error(self, message: str):
        raise ConfigError(self.prog, message)


def _add_experiment_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--params", metavar="FILE", help="experiment YAML or a run's run.yaml (default: the "
                        "bundled 8-rooms hierarchy, one seed)")
    parser.add_argument("--runs", type=int, metavar="N", help="number of runs (seeds seed..seed+N-1)")
    parser.add_argument("--seed", type=int, metavar="S", help="seed of the first run")
    parser.add_argument("--out", metavar="DIR", help="output root (default: an experiment file's out, else 'outputs'; never "
                        "the out a run.yaml recorded)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config value, e.g. levels.grid.algorithm.total_steps=20000 (repeatable)")
    parser.add_argument("--address", metavar="ADDR", help="run the trials on an existing Ray cluster "
                        "(e.g. auto or 10.0.0.1:6379) instead of a local one")


#: Options whose value is a path (taken as written, never parsed as YAML).
PATH_OPTIONS = ("params", "load", "out", "figures", "outputs")


def _check_paths(args) -> None:
    """An empty path would silently mean the working directory."""
    for name in PATH_OPTIONS:
        if getattr(args, name, None) == "":
            raise ConfigError(f"--{name}", "must not be empty (a path)")


def _check_count(value: int, flag: str, limit: int) -> None:
    if not 0 < value <= limit:
        raise ConfigError(flag, f"must be in [1, {limit}], got {value}")


def _check_outputs(out: str, where: str, address: str | None, local_ray: bool) -> None:
    """Before anything is written: the output root is writable, and the cluster, if any, answers, else the local
    Ray instance, if one is started, fits its directory."""
    from multinav.ray_session import check_ray

    check_writable_dir(out, where)
    check_ray(address, local_ray)


def _check_seed(seed: int | None) -> None:
    if seed is not None and not 0 <= seed < INT64_LIMIT:
        raise ConfigError("--seed", f"must be in [0, 2**63), got {seed}")


def _experiment_from_args(args):
    from multinav.experiment import check_settable, load_experiment

    for assignment in args.overrides:
        check_settable(assignment)
    overrides = list(args.overrides)
    if args.runs is not None:
        if args.runs <= 0:
            raise ConfigError("--runs", f"must be > 0, got {args.runs}")
        overrides.append(f"runs={args.runs}")
    if args.seed is not None:
        _check_seed(args.seed)
        overrides.append(f"seed={args.seed}")
    if args.runs is not None or args.seed is not None:
        # --runs/--seed replace explicit seeds; --seed alone keeps their number (a run.yaml holds one seed).
        if args.runs is None:
            overrides.append(f"runs={len(load_experiment(args.params).run_seeds)}")
        overrides.append("seeds=null")
    return load_experiment(args.params, overrides, out=args.out)


def cmd_train(args) -> int:
    from multinav.hierarchy import check_levels
    from multinav.runs import has_deep_level, run_experiment, summary_table

    exp = _experiment_from_args(args)
    check_levels(exp)
    _check_outputs(exp.out, "--out" if args.out is not None else "out", args.address, has_deep_level(exp))
    results = run_experiment(exp, address=args.address)
    print(summary_table(exp))
    failed = len(exp.run_seeds) - len(results)
    if failed:
        print(f"{failed} run(s) failed; re-run the same command to retry them", file=sys.stderr)
        return 1
    return 0


def cmd_test(args) -> int:
    from multinav.testing import test_level

    if args.episodes is not None:
        _check_count(args.episodes, "--episodes", MAX_EVALUATION_EPISODES)
    return test_level(args.params, args.load, args.episodes, args.render, args.level, args.member)


def cmd_plot(args) -> int:
    from multinav.plot_command import plot_command

    if args.out is not None:
        check_writable_dir(args.out, "--out")
    _check_seed(args.seed)
    return plot_command(args.targets, args.out, args.ci, args.tolerance, args.outputs, args.together,
                        args.in_progress, args.deep, args.seed)


def cmd_tune(args) -> int:
    from multinav.tuning import tune_command

    return tune_command(args.params, args.address, args.out, args.overrides)


def cmd_reproduce(args) -> int:
    from multinav.figures import DEEP_FIGURES
    from multinav.reproduce import reproduce

    _check_outputs(args.out, "--out", args.address, args.figure in DEEP_FIGURES)
    if args.figures is not None:
        check_writable_dir(args.figures, "--figures")
    _check_seed(args.seed)
    return reproduce(args.figure, args.out, args.figures, args.address, args.seed)


def cmd_analyze(args) -> int:
    from multinav.analysis import analyze_command

    return analyze_command(args.what, args.runs, args.window, args.episodes, args.step, args.gamma,
                           args.fill_unvisited)


def cmd_bench(args) -> int:
    if args.steps is not None:
        _check_count(args.steps, "--steps", INT64_LIMIT - 1)
    if args.what == "tabular":
        if args.replay is not None:
            raise ConfigError("--replay", "only bench dqn trains on a replay buffer")
        if args.network is not None:
            raise ConfigError("--network", "only bench dqn has networks")
        from multinav.tabular.bench import bench_tabular

        bench_tabular(steps=args.steps)
    else:
        from multinav.rllib.bench import bench_dqn

        bench_dqn(**({"env_steps": args.steps} if args.steps else {}), replay=args.replay,
                  **({"networks": (args.network,)} if args.network else {}))
    return 0


def cmd_automaton(args) -> int:
    import json
    import time

    from multinav.envs import logic
    from multinav.envs.maps import RoomsMap
    from multinav.envs.fluents import make_fluents
    from multinav.envs.tasks import make_task

    start = time.perf_counter()
    try:
        dfa = logic.compile_formula(args.formula, args.logic)
    except logic.FormulaError as err:
        raise ConfigError("--formula", str(err)) from None
    header = [f"{args.logic}: {args.formula}", f"compiled in {1000 * (time.perf_counter() - start):.1f} ms"]
    if args.fluents is not None:
        # As the product would use it: atoms checked, and the paper's tasks in their hand-coded numbering.
        letters = RoomsMap.load(args.map or ("rooms8" if args.fluents == "rooms" else "office")).rooms
        task = make_task(args.logic, args.formula, make_fluents(args.fluents, letters, {}), "--formula")
        numbering = "canonical" if task.dfa is dfa else f"the paper's {type(task).__name__} (docs/reference.md)"
        problem = task.exact_model_problem(letters)
        header += [f"numbering: {numbering}",
                   f"exact model: {'valid' if problem is None else 'refused, ' + problem}"]
        dfa = task.dfa
    if args.json:
        print(json.dumps(logic.automaton_json(dfa)))
    elif args.dot:
        print(logic.automaton_dot(dfa))
    else:
        print("\n".join(header + [logic.automaton_text(dfa)]))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="multinav", description="Reward shaping from a hierarchy of abstractions "
                     "(Cipollone et al., AAAI 2023).")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    train = sub.add_parser("train", help="train every run of an experiment, level by level, top down")
    _add_experiment_arguments(train)
    train.set_defaults(func=cmd_train)

    test = sub.add_parser("test", help="greedy episodes of a saved level (table or checkpoint)")
    test.add_argument("--params", required=True, metavar="RUN_YAML", help="the run.yaml of the run")
    test.add_argument("--load", required=True, metavar="MODEL", help="a saved table (models/<level>/passive.npy), "
                      "a level's models directory, a deep level's checkpoint directory, or a run directory (its "
                      "bottom level); a run's level is checked to be --params' level")
    test.add_argument("--level", help="level name (default: inferred from the --load path; a run directory's bottom "
                      "level)")
    test.add_argument("--episodes", type=int, default=None, metavar="N",
                      help="greedy episodes (default 10; 1 with --render on a deep level, whose episodes are long)")
    test.add_argument("--render", action="store_true", help="print the map with the agent at every step")
    test.add_argument("--member", choices=["output", "active", "passive"], default="output",
                      help="deep level: whose greedy policy (output = passive with shaping, the one net without; "
                      "active = the shaped learner, the paper's plotted policy)")
    test.set_defaults(func=cmd_test)

    plot = sub.add_parser("plot", help="figures (PNG, PDF) and convergence tables from run outputs")
    from multinav.figures import FIGURES
    from multinav.plot_command import add_plot_arguments

    add_plot_arguments(plot)
    plot.set_defaults(func=cmd_plot)

    tune = sub.add_parser("tune", help="grid search over config keys × seeds through Ray Tune, ranked")
    tune.add_argument("--params", required=True, metavar="FILE", help="a tune config (see tune_configs/)")
    tune.add_argument("--out", metavar="DIR", help="output root (default: the tune config's out, else the "
                      "experiment's); Tune's own files go to <out>/.tune/<tune name>")
    tune.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                      help="override a value of the base experiment at every grid point (repeatable)")
    tune.add_argument("--address", metavar="ADDR", help="an existing Ray cluster to run on")
    tune.set_defaults(func=cmd_tune)

    reproduce = sub.add_parser("reproduce", help="train what is missing for a paper figure, then plot it")
    from multinav.figures import DEEP_FIGURES

    reproduce.add_argument("figure", choices=[*FIGURES, "tabular", *DEEP_FIGURES],
                           help="a figure, tabular for the four tabular ones, or a deep-level (Fig. 6) figure")
    reproduce.add_argument("--out", default="outputs", metavar="DIR", help="run outputs root (default outputs)")
    reproduce.add_argument("--figures", default=None, metavar="DIR",
                           help="where figures and tables go (default: <out>/figures; the committed ones, shown by "
                           "REPRODUCTION.md, were made with --figures experiments/results)")
    reproduce.add_argument("--address", metavar="ADDR", help="an existing Ray cluster to run on")
    reproduce.add_argument("--seed", type=int, metavar="S", help="every experiment's runs from seed S on, as many "
                           "as it has: another sample of the figure (the same seeds give the same runs; default: "
                           "the configs' seeds)")
    reproduce.set_defaults(func=cmd_reproduce)

    automaton = sub.add_parser("automaton", help="compile an LTLf or LDLf task formula and print its minimal DFA")
    automaton.add_argument("--formula", required=True, help="the formula (syntax: multinav/envs/logic.py)")
    automaton.add_argument("--logic", required=True, choices=["ltlf", "ldlf"], help="its logic")
    automaton.add_argument("--fluents", choices=["rooms", "office"], help="check the atoms against this fluent set "
                           "and print the automaton as the product uses it")
    automaton.add_argument("--map", metavar="NAME", help="the map of the fluents (default rooms8 for rooms, office "
                           "for office)")
    output = automaton.add_mutually_exclusive_group()
    output.add_argument("--json", action="store_true", help='{"atoms", "states", "initial", "accepting", "delta"}: '
                        "delta[q][k] is the successor of q under interpretation k, bit j of k is atoms[j]")
    output.add_argument("--dot", action="store_true", help="Graphviz source")
    automaton.set_defaults(func=cmd_automaton)

    analyze = sub.add_parser("analyze", help="measurements on runs (potential: learned vs exact V*; episodes: "
                             "goal and sink episodes over training; support: replay data near each member's "
                             "greedy route)")
    analyze.add_argument("what", choices=["potential", "episodes", "support"], help="potential: how close "
                         "the upper level's V̂* was, as the potential of the bottom level, to the exact V* of its "
                         "model (of a tabular bottom level: its own V̂*); episodes: the bottom level's training episodes that reached the goal or the "
                         "failure sink, per window of level steps; support: at a deep run's newest checkpoint, the "
                         "replay rows near the states each member's greedy episodes visit")
    analyze.add_argument("runs", nargs="+", metavar="RUN_DIR", help="run directories (<out>/<exp>/seed<S>); "
                         "potential: finished")
    analyze.add_argument("--window", type=int, default=100_000, help="episodes: level steps per window")
    analyze.add_argument("--episodes", type=int, default=10, help="support: greedy episodes per member (the "
                         "evaluation's at the checkpoint's step first)")
    analyze.add_argument("--step", type=int, default=None, help="support: the checkpoint of this level step (default: "
                         "the newest)")
    analyze.add_argument("--gamma", type=float, default=None, help="potential, a run whose bottom level is tabular: "
                         "the γ of the shaping term (default: the level's own)")
    analyze.add_argument("--fill-unvisited", default=None, metavar="LEVEL", help="potential, a run whose bottom "
                         "level is tabular: measure its V̂* as shaping.fill_unvisited: LEVEL would hand it down")
    analyze.set_defaults(func=cmd_analyze)

    bench = sub.add_parser("bench", help="throughput against a baseline measured in the same run")
    bench.add_argument("what", choices=["tabular", "dqn"], help="which learner")
    bench.add_argument("--steps", type=int, default=None, help="env steps to measure")
    bench.add_argument("--replay", type=Path, default=None, metavar="RUN_DIR",
                       help="dqn: train on the latest replay buffers of a deep run's seeds (<out>/<experiment>), "
                            "late-training automaton states, instead of each seed's first 1000 steps")
    bench.add_argument("--network", choices=["paper", "reference"], default=None,
                       help="dqn: the Q-nets measured (default: both, in the same rounds)")
    bench.set_defaults(func=cmd_bench)
    return parser


def main(argv: list[str] | None = None) -> int:
    from multinav.envs.maps import MapError
    from multinav.ray_session import RayStartError

    with interrupts.command():
        try:
            args = build_parser().parse_args(argv)
            check_environment()
            _check_paths(args)
            code = args.func(args)
            interrupts.raise_if_interrupted()  # a Ctrl-C whose KeyboardInterrupt was lost on the way still counts
            return code
        except (ConfigError, MapError) as err:
            print(f"error: {err}", file=sys.stderr)
            return EXIT_BAD_INPUT
        except OSError as err:
            # A full or read-only disk, a name too long, a permission: our writes are atomic, so nothing half-written
            # is left, and the same command resumes once the cause is fixed.
            names = " -> ".join(str(name) for name in (err.filename, err.filename2) if name is not None)
            print(f"error: {names or 'output'}: {err.strerror or err}", file=sys.stderr)
            return EXIT_BAD_INPUT
        except KeyboardInterrupt:
            signum = interrupts.received()
            how = "" if signum == signal.SIGINT else f" ({signum.name})"
            print(f"interrupted{how}: finished runs are kept; the same command resumes the others", file=sys.stderr)
            return 128 + signum  # as a shell reports a command a signal ended: 130 (Ctrl-C), 143, 129
        except RayStartError as err:
            print(f"error: {err}", file=sys.stderr)
            return 1


if __name__ == "__main__":
    sys.exit(main())
