"""The README, followed as a newcomer would: every command of its ```bash blocks, in order, from the root of a fresh
copy of the repository (relative paths, the default ``--out outputs``), each of which must succeed.

How it works (kept simple so that README edits need no change here):

* **Commands**: every line of every ```bash block of README.md, with ``\\`` continuations joined and comment-only
  lines dropped, run by ``bash -c`` (so trailing ``# comments`` are just comments) with this interpreter's ``bin/``
  first on PATH. A block right after a line ``<!-- readme-test: skip (<why>) -->`` (invisible on GitHub) is not run:
  say why in the marker.
* **Budgets**: the copy's experiment files (``experiments/*/*.yaml``, ``multinav/default.yaml``, ``tune_configs/``)
  are shrunk by :func:`shrink` (one seed, 4 evaluations per tabular level, a few hundred steps of a deep level, 2
  points of a grid search), so that the commands run verbatim and write where the README says. Values written in a
  command win over the files; :data:`REWRITES` lists the few commands made smaller here, and each of its patterns
  must match the README (``test_rewrites_and_markers_match_the_readme``), so the two cannot drift apart.
* Afterwards: the committed ``experiments/results/`` are untouched, and a few outputs the README names exist.
* ``python -m multinav`` from the copy's root imports the copy's package (the working directory comes first on
  ``sys.path``), so its shrunk ``default.yaml`` is the default experiment.
"""

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parent.parent
README = REPO / "README.md"
SKIP_MARKER = "<!-- readme-test: skip"
#: (pattern, replacement): commands whose own arguments set a long budget, made small here.
END = r"(?=\s*(#.*)?$)"  # the end of a command, before its trailing comment
REWRITES = [
    (r"^(python -m multinav bench tabular)" + END, r"\1 --steps 20000"),
    (r"^(python -m multinav bench dqn)" + END, r"\1 --steps 200"),
]
COMMAND_TIMEOUT = 600  # s: a hung command fails the test instead of CI
MAX_RUNS = 1
TABULAR_EVALUATIONS = 4
DEEP = {"total_steps": 600, "learning_starts": 100, "checkpoint_interval": 300, "target_update_interval": 100,
        "updates_per_step": 1, "epsilon_decay_steps": None}


def readme_commands(text: str) -> tuple[list[str], int]:
    """The commands of the README's bash blocks in order, and how many blocks were skipped by a marker."""
    blocks = bash_blocks(text)
    return [c for commands, skip in blocks if not skip for c in commands], sum(skip for _, skip in blocks)


def bash_blocks(text: str) -> list[tuple[list[str], bool]]:
    """The README's bash blocks in order: each one's commands, and whether a marker skips it."""
    blocks, skip_next, block = [], False, None
    for line in text.splitlines():
        stripped = line.strip()
        if block is None:
            if stripped.startswith(SKIP_MARKER):
                skip_next = True
            elif stripped == "```bash":
                block = []
            continue
        if stripped != "```":
            block.append(line)
            continue
        joined = re.sub(r"\\\n\s*", "", "\n".join(block))  # continuation lines
        blocks.append(([c.strip() for c in joined.splitlines() if c.strip() and not c.strip().startswith("#")],
                       skip_next))
        skip_next, block = False, None
    assert block is None, "README.md: a ```bash block is not closed"
    assert not skip_next, f"README.md: a {SKIP_MARKER} ...--> marker is not followed by a ```bash block"
    return blocks


def rewrite(command: str) -> str:
    for pattern, replacement in REWRITES:
        command = re.sub(pattern, replacement, command)
    return command


def shrink(raw: dict) -> dict:
    """An experiment at a test's budget: at most MAX_RUNS seeds, tabular levels of TABULAR_EVALUATIONS evaluations
    (ε and learning-rate schedules within them), deep levels of DEEP's few hundred steps."""
    if "runs" in raw:
        raw["runs"] = min(raw["runs"], MAX_RUNS)
    for level in raw.get("levels") or []:
        algorithm, evaluation = level["algorithm"], level["evaluation"]
        if algorithm["kind"] == "dqn":
            algorithm.update(DEEP)
            level["evaluation"] = {**evaluation, "interval": 200, "episodes": 1}
        else:
            algorithm["total_steps"] = min(algorithm["total_steps"], TABULAR_EVALUATIONS * evaluation["interval"])
            if algorithm.get("epsilon_decay_steps"):
                algorithm["epsilon_decay_steps"] = min(algorithm["epsilon_decay_steps"], algorithm["total_steps"])
    if "grid" in raw:  # a tune config: 2 grid points (the first 2 values of its first key), one seed each
        raw["grid"] = {key: values[:2] if i == 0 else values[:1] for i, (key, values) in enumerate(raw["grid"].items())}
        raw["seeds"] = raw.get("seeds", [0])[:1]
    return raw


def fresh_copy(destination: Path) -> Path:
    """The files a clone of this working tree would have (tracked and new, not ignored: no outputs)."""
    listed = subprocess.run(["git", "-C", str(REPO), "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
                            capture_output=True, check=True).stdout.decode().split("\0")
    for name in filter(None, listed):
        source = REPO / name
        if source.is_file():  # ls-files still lists a tracked file deleted in the working tree
            target = destination / name
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(source.read_bytes())
    for path in [*destination.glob("experiments/*/*.yaml"), *destination.glob("tune_configs/*.yaml"),
                 destination / "multinav" / "default.yaml"]:
        path.write_text(yaml.safe_dump(shrink(yaml.safe_load(path.read_text())), sort_keys=False))
    return destination


def run(command: str, cwd: Path, env: dict) -> tuple[int | None, str]:
    """Exit code and output of one command; past COMMAND_TIMEOUT its whole process group (Ray's processes
    included) is killed and the code is None."""
    process = subprocess.Popen(["bash", "-eo", "pipefail", "-c", command], cwd=cwd, env=env, text=True,
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        output, _ = process.communicate(timeout=COMMAND_TIMEOUT)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        output, _ = process.communicate()
        return None, f"{output}\n(killed after {COMMAND_TIMEOUT} s)"
    return process.returncode, output


def test_rewrites_and_markers_match_the_readme():
    commands, skipped = readme_commands(README.read_text())
    assert len(commands) >= 10 and skipped >= 1
    for pattern, _ in REWRITES:
        assert any(re.search(pattern, c) for c in commands), f"REWRITES: {pattern!r} matches no README command"
    # The mechanism itself, on a small README.
    text = ("x\n```bash\npython a \\\n    --b   # c\n# only a comment\n\npython d\n```\n"
            f"{SKIP_MARKER} (needs a cluster) -->\n```bash\nray start\n```\n```python\nprint()\n```\n")
    assert readme_commands(text) == (["python a --b   # c", "python d"], 1)
    assert shrink({"runs": 10, "levels": [
        {"algorithm": {"kind": "q_learning", "total_steps": 290000, "epsilon_decay_steps": 200000},
         "evaluation": {"interval": 1000, "episodes": 10}}]}) == {"runs": 1, "levels": [
        {"algorithm": {"kind": "q_learning", "total_steps": 4000, "epsilon_decay_steps": 4000},
         "evaluation": {"interval": 1000, "episodes": 10}}]}
    assert shrink({"experiment": "e.yaml", "grid": {"a": [1, 2, 3], "b": [4, 5]}, "seeds": [0, 1, 2]}) == \
        {"experiment": "e.yaml", "grid": {"a": [1, 2], "b": [4]}, "seeds": [0]}


def test_the_run_counts_of_reproduce_tabular_are_the_experiment_files():
    """README's and REPRODUCTION.md's "N experiments × M seeds" of `reproduce tabular` match experiments/."""
    runs = {}
    for figure in ("fig2a", "fig2b", "fig3", "fig4"):
        for path in (REPO / "experiments" / figure).glob("*.yaml"):
            raw = yaml.safe_load(path.read_text())
            runs[raw["name"]] = raw["runs"]
    counted = f"{len(runs)} experiments × {set(runs.values()).pop()} seeds"
    assert len(set(runs.values())) == 1
    for document in (README, REPO / "REPRODUCTION.md"):
        line = next(line for line in document.read_text().splitlines()
                    if line.startswith("python -m multinav reproduce tabular"))
        assert counted in line, f"{document.name}: {line!r} should say {counted!r}"


def committed_results(root):
    """Every file under experiments/results (subdirectories too), by its path there, with its bytes."""
    results = root / "experiments" / "results"
    return {str(p.relative_to(results)): p.read_bytes() for p in sorted(results.rglob("*")) if p.is_file()}


def test_readme_walkthrough(tmp_path):
    """Every README command in order on a fresh copy; afterwards the committed figures are untouched and the
    outputs the README names exist."""
    root = fresh_copy(tmp_path / "clone")
    results = committed_results(root)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    env.pop("PYTHONPATH", None)
    commands, _ = readme_commands(README.read_text())
    outputs, start = {}, time.time()
    for command in map(rewrite, commands):
        began = time.time()
        code, output = run(command, root, env)
        assert code == 0, f"README command failed ({code}): {command}\n{output[-4000:]}"
        outputs[command] = output
        print(f"{time.time() - began:6.1f} s  {command}")
    print(f"{time.time() - start:6.1f} s  in all, {len(commands)} commands")
    assert committed_results(root) == results
    test = next(o for c, o in outputs.items() if c.startswith("python -m multinav test") and "--episodes 5" in c)
    assert "5 greedy episodes" in test
    figures = root / "outputs" / "figures"
    for figure in ("fig2a", "fig2b", "fig3", "fig4"):
        assert (figures / f"{figure}.png").is_file() and (figures / f"{figure}-table.md").is_file(), figure
    assert "| rooms8-shaped | Q-learning + RS (ours) |" in (figures / "fig3-table.md").read_text()
    assert all((root / "outputs" / "rooms8-shaped" / f"seed{s}" / "finished.json").is_file() for s in range(3))
    # What the README says of `test` without --episodes: one rendered episode of a deep level (the one it trained).
    deep = next(c for c in commands if c.startswith("python -m multinav test") and "models/continuous" in c)
    code, output = run(re.sub(r"--episodes \d+", "--render", deep), root, env)
    assert code == 0 and "continuous: 1 greedy episode:" in output, output[-2000:]
    assert "===== episode 1/1 =====" in output and "===== end of episode 1/1: " in output, output[-2000:]


def test_the_own_env_example_runs_as_written(tmp_path, monkeypatch):
    """The Python of "Use the method on your own env", as written, from a fresh working directory: both members
    evaluated, the checkpoint where it says, and the algorithm restored from it at its iteration."""
    body = README.read_text().split("\n## Use the method on your own env\n", 1)[1].split("\n## ", 1)[0]
    (block,) = re.findall(r"```python\n(.*?)```", body, re.S)
    assert len(block.strip().splitlines()) <= 17
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    try:
        exec(compile(block, "README.md", "exec"), namespace)
        result, algo = namespace["result"], namespace["algo"]
        assert set(result["evaluation"]) == {"env_runners", "passive", "active"}
        assert result["env_runners"]["num_env_steps_sampled_lifetime"] == 2000
        assert (tmp_path / "outputs" / "cartpole-apdqn" / "learner").is_dir()
        assert algo.iteration == 1 and algo.trainer.runs[0].step == 2000
    finally:
        if "algo" in namespace:
            namespace["algo"].stop()


#: Options of the multinav commands whose value is a path the command reads.
READ_OPTIONS = {"--params", "--load", "--replay"}


def paths_read(argv: list[str]) -> list[str]:
    """The paths a multinav command line reads: option values, `analyze`'s run directories, `plot`'s directory
    targets (a target without '/' is a figure name)."""
    read = [argv[i + 1] for i, arg in enumerate(argv[:-1]) if arg in READ_OPTIONS]
    positional = [a for i, a in enumerate(argv)
                  if not a.startswith("-") and (i == 0 or not argv[i - 1].startswith("-"))]
    if argv[0] == "analyze":
        read += positional[2:]
    if argv[0] == "plot":
        read += [a for a in positional[1:] if "/" in a]
    return read


def run_dirs_made(argv: list[str]) -> list[Path]:
    """The run directories a `train`, `reproduce` or `tune` command line makes (relative to the repository)."""
    from multinav.__main__ import _experiment_from_args, build_parser
    from multinav.figures import figure_experiments
    from multinav.reproduce import TABULAR
    from multinav.tuning import load_tune

    args = build_parser().parse_args(argv)
    if argv[0] == "train":
        experiments = [_experiment_from_args(args)]
    elif argv[0] == "reproduce":
        figures = TABULAR if args.figure == "tabular" else [args.figure]
        experiments = [exp for figure in figures for exp in figure_experiments(figure, args.out, args.seed)]
    elif argv[0] == "tune":
        experiments = [exp for _, exp in load_tune(args.params, args.out, args.overrides)[2]]
    else:
        return []
    return [exp.run_dir(seed) for exp in experiments for seed in exp.run_seeds]


def test_every_path_a_readme_command_reads_was_made_by_an_earlier_one(monkeypatch):
    """A path a command reads (skipped blocks included: `bench dqn --replay` pointed at a directory that only the
    hours-long `reproduce fig6` makes) is in the repository, or under or above a run directory that an earlier
    command of a block that is run makes."""
    import shlex

    monkeypatch.chdir(REPO)
    made: list[Path] = []
    checked = 0
    for command, skipped in [(c, skip) for commands, skip in bash_blocks(README.read_text()) for c in commands]:
        words = shlex.split(command, comments=True)
        if words[:3] != ["python", "-m", "multinav"]:
            if words[:1] == ["cp"]:
                made.append(Path(words[-1]).absolute())
            continue
        argv = words[3:]
        for path in paths_read(argv):
            target = Path(path).absolute()
            checked += 1
            assert target.exists() and not str(target).startswith(str(REPO / "outputs")) or any(
                target == d or d in target.parents or target in d.parents for d in made), \
                f"README: `{command}` reads {path}, which no earlier README command makes"
        # A skipped block (hours of training) is not run by a reader following the README: it makes nothing.
        if not skipped and not any(Path(p).absolute().is_relative_to(REPO / "outputs") for p in paths_read(argv)):
            made += [d.absolute() for d in run_dirs_made(argv)]
    assert checked >= 8
