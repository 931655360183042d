"""Runs of an experiment, one per seed. Without ``--address`` a command runs its tabular runs itself (in this process,
or one worker process per core: :mod:`multinav.local_runs`), since a run is a second of kernels and a Ray instance
and a Tune trial cost more than that to start. Deep runs, every run of a command given ``--address`` and every run of
``multinav tune`` are Ray Tune trials (at most ``max_concurrent`` at once, 1 CPU each): the seeds of a deep experiment
share trials in batches of ``batch_seeds`` (trained together), tabular runs share a few trials (see
:func:`group_runs`).

Layout of a run: ``<out>/<experiment>/seed<S>/`` with ``run.yaml`` (the resolved config for that seed plus
provenance: git commit, diff of uncommitted changes, package versions; ``train --params run.yaml`` re-runs exactly
that run), ``logs/<level>/evaluation.csv``, ``models/<level>/`` and, once every level is done, ``finished.json``.
A run with ``finished.json`` is skipped; an unfinished one resumes (finished levels are loaded, the rest retrained).

Ray and Tune are imported inside the functions that use them: a command whose runs are all tabular never loads them.
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path

from multinav import local_runs
from multinav.config import from_dict, to_dict
from multinav.evaluation import read_csv
from multinav.experiment import ExperimentConfig
from multinav.interrupts import raise_if_interrupted
from multinav.levels import is_deep
from multinav.metrics import TOLERANCE, first_step, relative_gap, within_tolerance
from multinav.progress import Progress, failure, print_line, run_work
from multinav.ray_session import ray_session
from multinav.run_store import check_same_run, is_finished, provenance, run_label, train_run


#: Seconds between two Tune reports of one run's tabular evaluations. A report waits for a round trip through Tune's
#: loop (measured ≈ 27 ms on the loaded 2-core machine) and a tabular level evaluates hundreds of times a second.
REPORT_INTERVAL = 1.0


class _TuneReports:
    """One run's reports to Tune. A deep level's evaluations (minutes apart) and notices go one by one, as they
    come; a tabular level's are sent in batches, the first at once, then at most one batch per
    :data:`REPORT_INTERVAL`, the rest when the run ends (:meth:`flush`): ``{"event": "evaluations", "run", **the
    last row, "evaluations": [every row]}``, which our loggers write as one result per row (:func:`_tune_loggers`)."""

    def __init__(self, run: str, exp: ExperimentConfig):
        self.run = run
        self.deep_levels = {level.name for level in exp.levels if is_deep(level)}
        self.rows: list[dict] = []
        self.sent = -math.inf

    def __call__(self, row: dict) -> None:
        from ray import tune

        if "event" in row or row.get("level") in self.deep_levels:
            self.flush()
            tune.report({"event": "evaluation", "run": self.run, **row})
            return
        self.rows.append(row)
        if time.monotonic() - self.sent >= REPORT_INTERVAL:
            self.flush()

    def flush(self) -> None:
        from ray import tune

        if self.rows:
            tune.report({"event": "evaluations", "run": self.run, **self.rows[-1], "evaluations": self.rows})
            self.rows, self.sent = [], time.monotonic()


def _trial(config: dict, plan: dict) -> None:
    """Tune function trainable: the runs ``plan`` gives this trial's config, one after the other (a trial costs
    seconds to start, so tabular runs on a cluster share a few trials), or a batch of a deep experiment's seeds
    trained together (:func:`multinav.rllib.batch.run_batch`). A run that fails is reported and the group goes on."""
    from ray import tune

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.chdir(plan["cwd"])  # Tune starts trials in their own directory; user code may expect the caller's
    runs = plan["trials"][trial_key(config)]
    batched = len(runs) > 1 and has_deep_level(from_dict(ExperimentConfig, plan["experiments"][runs[0][0]], ""))
    failures = []
    jobs = []
    for name, seed in runs:
        exp = from_dict(ExperimentConfig, plan["experiments"][name], "")

        def job(report, exp=exp, seed=seed) -> None:
            train_run(exp, seed, plan["provenance"], report)

        jobs.append((run_label(exp, seed), job, _TuneReports(run_label(exp, seed), exp)))

    def finish(run: str, reports: _TuneReports, err: BaseException | None) -> None:
        reports.flush()
        if err is None:
            tune.report({"event": "finished", "run": run})
        else:
            message, os_error = failure(err)
            failed = {"event": "failed", "run": run, "error": message}
            if os_error is not None:  # the disk or the OS, not the code: the driver ends with one line naming it
                failed["os_error"] = os_error
            else:
                failures.append(f"{run}: {message}")
            tune.report(failed)

    if batched:
        from multinav.rllib.batch import run_batch

        for (run, _, reports), err in zip(jobs, run_batch([(job, reports) for _, job, reports in jobs])):
            finish(run, reports, err)
    else:
        for run, job, reports in jobs:
            try:
                job(reports)
            except Exception as err:  # noqa: BLE001 - reported to the driver, and the trial fails at its end
                finish(run, reports, err)
            else:
                finish(run, reports, None)
    if failures:
        raise RuntimeError("; ".join(failures))


def trial_key(config: dict) -> str:
    """A trial's config as text: its key in the plan of runs."""
    return json.dumps(config, sort_keys=True)


def run_experiment(exp: ExperimentConfig, address: str | None = None, log=print_line) -> list[dict]:
    """All runs of one experiment; see :func:`run_experiments`."""
    return run_experiments([exp], address, log)[exp.name]


def run_experiments(exps: list[ExperimentConfig], address: str | None = None, log=print_line,
                    trial_configs: dict[tuple[str, int], dict] | None = None,
                    session: str | None = None) -> dict[str, list[dict]]:
    """Every run of every experiment; finished runs are skipped. Without ``address`` and ``trial_configs`` the
    tabular runs run here first (:func:`multinav.local_runs.run_local`), then the deep ones as Tune trials; with
    either, every run is a Tune trial, all in one Tune session.

    ``trial_configs`` maps (experiment name, seed) to the Tune config of that run's trial, making every run a trial
    of its own (a grid search: the point's swept keys and the seed); ``session`` names Tune's directory
    (``<out>/.tune/<session>``). Returns, per experiment name, the summaries of its finished runs (a failed run has
    none)."""

    for exp in exps:
        for seed in exp.run_seeds:
            check_same_run(exp, seed)
    pending = []
    for exp in exps:
        for seed in exp.run_seeds:
            if is_finished(exp, seed):
                log(f"{run_label(exp, seed)}: finished earlier, skipped")
            else:
                pending.append((exp, seed))
    if pending:  # run records are written as each run starts
        limits = [exp.max_concurrent for exp in exps if exp.max_concurrent is not None]
        progress = Progress(len(pending), log, {run_label(exp, seed): run_work(exp.levels) for exp, seed in pending})
        here, trials = [], []
        for item in pending:
            (here if address is None and trial_configs is None and not has_deep_level(item[0]) else trials).append(item)
        if here:
            local_runs.run_local(here, min(limits, default=None), provenance(), progress)
        if trials:
            _run_trials(trials, min(limits, default=None), address, progress, trial_configs, session)
        if progress.os_errors:  # e.g. a disk that filled up: what finished is kept, the same command resumes the rest
            raise OSError(*progress.os_errors[0])
    return {exp.name: [json.loads((exp.run_dir(s) / "finished.json").read_text())
                       for s in exp.run_seeds if is_finished(exp, s)] for exp in exps}


def has_deep_level(exp: ExperimentConfig) -> bool:
    return any(is_deep(level) for level in exp.levels)


def group_runs(pending: list[tuple[ExperimentConfig, int]], max_concurrent: int) -> list[list[tuple]]:
    """Trials: the seeds of a deep experiment in batches of its ``seeds_per_trial`` (``batch_seeds`` or its default;
    hours; trained together in one process and one stacked module, each seed with its own checkpoints); tabular runs
    in groups of at least 3, at most 4 groups per concurrent slot, which keeps the slots busy to the end while paying
    the trial start-up a handful of times."""
    deep: dict[int, list[tuple]] = {}
    for item in pending:
        if has_deep_level(item[0]):
            deep.setdefault(id(item[0]), []).append(item)
    per_experiment = [[items[i:i + items[0][0].seeds_per_trial] for i in range(0, len(items),
                                                                           items[0][0].seeds_per_trial)]
                      for items in deep.values()]
    # Deep trials take hours: interleave the experiments in proportion to their trials (an arm of 10 seeds starts
    # two for each one of an arm of 5), so that a figure stopped half way has every arm at the same share of its seeds.
    order = sorted((k / len(trials), e, k) for e, trials in enumerate(per_experiment) for k in range(len(trials)))
    batches = [per_experiment[e][k] for _, e, k in order]
    tabular = [item for item in pending if not has_deep_level(item[0])]
    n_groups = min(4 * max_concurrent, -(-len(tabular) // 3))
    return batches + [tabular[g::n_groups] for g in range(n_groups)]


def _run_trials(pending: list[tuple[ExperimentConfig, int]], max_concurrent: int | None, address: str | None,
                progress: "Progress", trial_configs: dict[tuple[str, int], dict] | None = None,
                session: str | None = None) -> None:
    """The pending runs as Tune trials, at most ``max_concurrent`` (None: one per CPU of the cluster) at once.

    A trial's config is small (Tune repeats it in every report): the swept keys and seed of a grid search, else the
    first run it holds and how many; the experiments themselves reach the trials once, through the object store."""
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")  # our progress lines replace Tune's tables
    # Ctrl-C is ours (multinav.interrupts: recorded, raised between two steps of Tune's loop, exit 130); Tune's own
    # handler would make fit() stop the trials and return as if they had ended.
    os.environ["TUNE_DISABLE_SIGINT_HANDLER"] = "1"
    import ray
    from ray import tune
    from ray.tune.search import BasicVariantGenerator


    with ray_session(address):
        cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))
        concurrent = cpus if max_concurrent is None else min(max_concurrent, cpus)
        if trial_configs is None:
            groups = group_runs(pending, concurrent)
            configs = [{"experiment": group[0][0].name, "seed": group[0][1], "runs": len(group)} for group in groups]
        else:
            groups = [[item] for item in pending]
            configs = [trial_configs[(exp.name, seed)] for exp, seed in pending]
        deep = any(has_deep_level(exp) for exp, _ in pending)
        plan = {"cwd": os.getcwd(), "provenance": provenance(deep=deep),
                "experiments": {exp.name: to_dict(exp) for exp, _ in pending},
                "trials": {trial_key(c): [(exp.name, seed) for exp, seed in g] for c, g in zip(configs, groups)}}
        names = {trial_key(c): _trial_name(g) for c, g in zip(configs, groups)}

        def trial_name(trial) -> str:
            return f"{names[trial_key(trial.config)]}-{trial.trial_id}"

        first = pending[0][0]
        tuner = tune.Tuner(
            tune.with_resources(tune.with_parameters(_trial, plan=plan), {"cpu": 1}),
            # Each trial's config exactly as given; Tune resolves a preset config against the space's keys.
            param_space={key: None for key in configs[0]},
            tune_config=tune.TuneConfig(search_alg=BasicVariantGenerator(points_to_evaluate=configs,
                                                                         max_concurrent=concurrent),
                                        num_samples=len(configs), trial_name_creator=trial_name,
                                        trial_dirname_creator=trial_name,
                                        # A tabular trial's process, its imports and loaded kernels serve the next
                                        # one (seconds per trial here); a deep trial's threads and nets are left to
                                        # end with its process.
                                        reuse_actors=not deep),
            run_config=tune.RunConfig(storage_path=str(Path(first.out) / ".tune"),
                                      name=session or (first.name if len({e.name for e, _ in pending}) == 1
                                                       else "multi"),
                                      verbose=0, callbacks=[_progress_callback(progress), *_tune_loggers(),
                                                            _interrupt_callback()],
                                      failure_config=tune.FailureConfig(max_failures=0)),
        )
        tuner.fit()


def _interrupt_callback():
    """The safe point of Tune's loop (it runs inside a deferred region, see :func:`multinav.ray_session.ray_session`):
    a recorded Ctrl-C ends ``fit()`` between two steps, as a KeyboardInterrupt, before anything is ranked."""
    from ray.tune import Callback


    class Interrupt(Callback):
        def on_step_begin(self, iteration, trials, **info):
            raise_if_interrupted()

    return Interrupt()


def _per_evaluation(result: dict) -> list[dict]:
    """A batch of evaluations (:class:`_TuneReports`) as the results one report per evaluation would have made."""
    rows = result.get("evaluations")
    if rows is None:
        return [result]
    base = {k: v for k, v in result.items() if k != "evaluations"}
    return [{**base, **row, "event": "evaluation"} for row in rows]


def _tune_loggers() -> list:
    """Tune's result.json, progress.csv and TensorBoard files with a result per evaluation, batches expanded;
    result.json without the config Tune adds to every report (it is in the trial's params.json once). TensorBoard's
    step is the evaluation's ``total_step`` (the figures' axis); the events without one (a run's end, a notice)
    are not curves."""
    from ray.tune.logger import CSVLoggerCallback, JsonLoggerCallback, TBXLoggerCallback
    from ray.tune.result import TIMESTEPS_TOTAL, TRAINING_ITERATION

    class MetricsJson(JsonLoggerCallback):
        def log_trial_result(self, iteration, trial, result):
            for row in _per_evaluation(result):
                super().log_trial_result(iteration, trial, {k: v for k, v in row.items() if k != "config"})

    class MetricsCsv(CSVLoggerCallback):
        def log_trial_result(self, iteration, trial, result):
            for row in _per_evaluation(result):
                super().log_trial_result(iteration, trial, row)

    class MetricsTensorBoard(TBXLoggerCallback):
        def log_trial_result(self, iteration, trial, result):
            for row in _per_evaluation(result):
                if "total_step" in row:  # Tune takes the iteration as the step where timesteps_total is 0
                    step = row["total_step"]
                    super().log_trial_result(iteration, trial,
                                             {**row, TIMESTEPS_TOTAL: step, TRAINING_ITERATION: step})

    return [MetricsJson(), MetricsCsv(), MetricsTensorBoard()]


def _trial_name(group: list[tuple[ExperimentConfig, int]]) -> str:
    """Short trial names: Tune's default spells out the config (past the file-name limit)."""
    first = f"{group[0][0].name}-seed{group[0][1]}"
    return f"{first}+{len(group) - 1}" if len(group) > 1 else first


def _progress_callback(progress: Progress):
    """A Tune callback passing the trials' reports to ``progress``."""
    from ray.tune import Callback

    class ProgressLines(Callback):
        def on_trial_result(self, iteration, trials, trial, result, **info):
            run, event = result.get("run"), result.get("event")
            if event == "notice":
                progress.notice(run, result["message"])
            elif event in ("finished", "failed"):
                progress.ended(run, result.get("error"), result.get("os_error"))
            elif event in ("evaluation", "evaluations"):  # a batch's last row stands for it
                progress.evaluation(run, result)

    return ProgressLines()


# ====================================================================================================== summary
def summary_table(exp: ExperimentConfig, tolerance: float = TOLERANCE) -> str:
    """Per run and level: final evaluation, exact gap to the optimum and the first total_step within tolerance."""
    header = f"{'run':<8} {'level':<11} {'steps':>8} {'length':>7} {'success':>7} {'exact':>7} {'optimal':>7} " \
             f"{'gap':>7} {'within 5% at':>13}"
    lines = [header, "-" * len(header)]
    for seed in exp.run_seeds:
        for level in exp.levels:
            path = exp.run_dir(seed) / "logs" / level.name / "evaluation.csv"
            if not path.exists():
                continue
            rows = read_csv(path)
            last = rows[-1]
            exact, optimal = last.get("exact_length"), last.get("optimal_length")
            if exact is not None and optimal:
                gap = f"{round(100 * relative_gap(exact, optimal), 1) + 0.0:6.1f}%"  # + 0.0: no "-0.0%"
                hit = first_step([r["total_step"] for r in rows],
                                 within_tolerance([r["exact_length"] for r in rows], optimal, tolerance))
                exact_s, optimal_s, hit_s = f"{exact:7.2f}", f"{optimal:7.2f}", "never" if hit is None else str(hit)
            else:
                gap = exact_s = optimal_s = hit_s = "-"
            lines.append(f"seed{seed:<4} {level.name:<11} {last['step']:>8} {last['length_mean']:7.2f} "
                         f"{last['success_rate']:7.2f} {exact_s:>7} {optimal_s:>7} {gap:>7} {hit_s:>13}")
    return "\n".join(lines)
