"""Throughput of the deep level (``python -m multinav bench dqn [--network paper|reference]``): for each network
(default both, in the same interleaved rounds, so that they see the same machine), ours alone, ours with 5 seeds
batched, and a floor for the same maths (a plain loop without RLlib, env or replay), the projected wall time of
Fig. 6, and the whole loop at the reference's ratio against its SGD-only floor. torch and the trainer are imported
inside the functions that use them, so that a bad ``--replay`` is refused before they load.

**Ours**: the real training loop of :mod:`multinav.rllib.level` on the office task (10 automaton states) at level 0
at the paper's replay ratio (16 SGD steps of 64 every 4 env steps) with prioritised replay: env stepping, ε-greedy
acting, replay, RLlib ``Learner.update`` of the stacked module, checkpoints and evaluations excepted. Shaped
(active + passive members, a constant-per-state potential) and plain (one member), each for 1 seed, for 5 seeds
batched in one trainer (10 and 5 members) and for every trial size ``experiments/fig6`` queues (``batch_seeds: 3``:
trials of 3 and 2 seeds), so that the projection of Fig. 6's wall time schedules the trials a ``reproduce fig6`` runs,
each at its own measured speed. Each seed's replay holds its first 1000 steps, or,
with ``--replay RUN_DIR``, the replay of that run's latest checkpoint of the same seed (:func:`load_replays`): late
in training a minibatch spans more automaton states, and the per-state block layer runs more, smaller matmuls.

**Floor**: the fastest correct implementation of the same update found here, for the 10 members of 5 shaped seeds
(and for the loop at the reference's ratio, its 1 member): the same maths (the paper's net: dense [64, 64] → the
selected 64-unit automaton block → dueling heads; the reference's with its 256-unit layers; double-Q Huber loss,
per-member gradient clipping and Adam), 16 SGD steps (an update call's) to one call of the C++ whole step ours trains
with (:class:`multinav.rllib.per_state.WholeSGDStep`) on minibatches of the trainer's replay prepared before timing
(rows sorted by automaton state, 32 of them cycled, so they stay in cache), no Python between steps, no RLlib, no
env, no replay. Its share therefore measures everything around the update in our loop (RLlib's update path, the env,
acting, replay sampling and priorities, minibatches fresh from the replay). Without the kernels it is the autograd
loop of the net's own passes on torch's ops. Measured alternatives that were slower here: the passes as C++ calls
with torch's loss, autograd and fused Adam between them (0.31 ms per member-update against 0.16 for the whole step in
one call, AVX2); with torch's ops, a hand-written backward (0.99× the time of autograd), all 10 blocks computed then
one gathered (1.5× the time with 3 automaton states in a minibatch, the same with all 10; see module.py), the block
kernels' gradient only for the gathered blocks (a sparse leaf; 1.16x faster than a dense one in the floor, 3-7%
slower in our loop).

**The loop at the reference's ratio** (``fig6-as-reference``'s schedule: 16 SGD steps of 64 after each episode,
experiments/fig6-reference/office-dqn.yaml), 1 plain seed: env steps/s of the whole training loop, checkpoints and
evaluations excepted, against its SGD-only floor (the env steps/s if the loop did nothing but its SGD steps at the
floor's speed, from the same loop's SGD steps per env step), the share, and the loop's overhead per env step (its time
per env step beyond the floor's: acting, the env, replay, RLlib's update path). With the replay's first steps the
episodes run to the time limit (1 update call per 200 steps); trained agents end episodes sooner, and do more SGD steps
per env step. The 700k-step run it projects is this loop's CPU time alone.

Times are the CPU time of this process (``time.thread_time``): the machine is shared (the lead's runs hold both
cores), and wall time would count the other processes' share of them; the configurations are interleaved in rounds,
so that all see the same machine, and compared within one run. The floor is timed on both sides of ours batched in
every round, and its share is the median over rounds of the ratio within a round: the machine's speed drifts over
seconds, by more than separates the two.
"""

from __future__ import annotations

import copy
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from multinav.config import ConfigError, EnvConfig, EvaluationConfig, ShapingConfig, TaskConfig
from multinav.envs.factory import make_env
from multinav.figures import figure_experiments
from multinav.levels import LevelConfig, LevelContext
from multinav.rllib.checkpoints import checkpoint_problem, list_checkpoints
from multinav.rllib.config import DQNConfig
from multinav.runs import group_runs

SEEDS = 5
CORES = 2
#: SGD steps per update call of the trainer at either ratio (16 minibatches every 4 env steps, or per episode).
CALL = 16
NETWORKS = ("paper", "reference")
#: The office task's time limit: an episode, and a whole update call at the reference's ratio, at most every 200 steps.
TIME_LIMIT = 200
#: Env steps of a 700k-step run (Fig. 6's shaped arms; ``fig6-as-reference``'s at 840k plain, 700k shaped).
RUN_STEPS = 700_000


def _office_level(shaped: bool, network: str = "paper", ratio: str = "paper"):
    """The office task's continuous level, ``network``'s Q-nets, at the paper's ratio or (``ratio`` reference) the
    reference's: 16 SGD steps of 64 after each episode (experiments/fig6-reference/office-dqn.yaml)."""
    schedule = {"update_on": "episodes", "updates_per_episode": CALL} if ratio == "reference" else \
        {"updates_per_step": 4, "rollout_fragment_length": 4}
    cfg = DQNConfig(total_steps=10**9, learning_starts=1000, checkpoint_interval=10**9, network=network, **schedule)
    return LevelConfig(name="continuous",
                       env=EnvConfig(kind="continuous_rooms", map="office", start=[16, 6], fail_p=0.03,
                                     time_limit=TIME_LIMIT),
                       task=TaskConfig(kind="office"), algorithm=cfg,
                       shaping=ShapingConfig(source="grid") if shaped else None,
                       evaluation=EvaluationConfig(interval=10**9, episodes=1))


def _trainer(shaped: bool, seeds: int, tmp: Path, network: str = "paper", ratio: str = "paper"):
    from multinav.rllib.level import DeepLevelTrainer

    level = _office_level(shaped, network, ratio)
    potential = (lambda obs: 0.01 * float(obs["automaton"])) if shaped else None
    # A run's layout (<experiment>/seed<S>/{logs,models}/<level>), so a bench trainer's checkpoints are a run's.
    ctxs = [LevelContext(level, np.random.SeedSequence(seed), tmp / f"seed{seed}/logs/{level.name}",
                         tmp / f"seed{seed}/models/{level.name}", lambda: make_env(level.env, level.task, "bench"),
                         potential, 0, lambda row: None)
            for seed in range(seeds)]
    trainer = DeepLevelTrainer(ctxs)
    trainer.train_until(level.algorithm.learning_starts)  # fill the replay buffers (no update yet)
    trainer.train_until(level.algorithm.learning_starts + 40)  # warm up the update path
    return trainer


def replay_checkpoints(source: Path) -> list[Path]:
    """The newest intact checkpoint of the continuous level of every seed of the run directory ``source``
    (``<out>/<experiment>``: ``seed<S>/models/continuous/checkpoint_*``), in seed order; a :class:`ConfigError`
    naming ``--replay`` if there is none."""

    found = []
    seeds = sorted((p for p in Path(source).glob("seed*") if p.name[4:].isdigit()), key=lambda p: int(p.name[4:]))
    for seed in seeds:
        intact = [c for c in list_checkpoints(seed / "models" / "continuous") if checkpoint_problem(c) is None]
        if intact:
            found.append(intact[-1])
    if not found:
        raise ConfigError("--replay", f"no intact checkpoint of a continuous level (seed<S>/models/continuous/"
                                      f"checkpoint_*) under {source}")
    return found


def read_replays(checkpoints: list[Path]) -> list[tuple[Path, dict]]:
    """The replay buffer state saved in each checkpoint (read once, loaded into every configuration)."""
    states = []
    for path in checkpoints:
        with np.load(path / "replay.npz") as data:
            states.append((path / "replay.npz", dict(data)))
    return states


def load_replays(trainer, replays: list[tuple[Path, dict]]) -> None:
    """Replace the replay of seed i of ``trainer`` by ``replays[i % len(replays)]`` (:func:`read_replays`), so that
    minibatches span the automaton states a run replays at that point of its training (late in Fig. 6 about 5 per
    member; the first 1000 steps of the default bench give 1 or 2, and a projection far too low)."""

    for i, run in enumerate(trainer.runs):
        path, state = replays[i % len(replays)]
        if len(state["sum_tree"]) != len(run.replay.sum_tree) or state["data/state"].shape[1:] != \
                run.replay.data["state"].shape[1:]:
            raise ConfigError("--replay", f"{path} is not a replay of the office task's continuous level with "
                                          f"buffer_size {run.replay.capacity}")
        run.replay.set_state(state)  # copies into the trainer's own arrays: the states can be shared


def automaton_states_per_minibatch(trainer, minibatches: int = 50) -> float:
    """Mean number of automaton states in a minibatch of one seed's replay (of s), over seeds: how many blocks the
    per-state layer of each member runs (the cost that grows as training reaches more of the task)."""
    counts = []
    for run in trainer.runs:
        indices, _ = run.replay.sample(minibatches, trainer.cfg.batch_size, np.random.default_rng(0))
        automaton = run.replay.data["automaton"][indices].reshape(minibatches, -1)
        counts += [len(np.unique(row)) for row in automaton]
    return float(np.mean(counts))


class Floor:
    """The floor (see the module docstring) for the members of ``trainer``, from its current weights."""

    def __init__(self, trainer, minibatches: int = 32):
        import torch

        from multinav.rllib.per_state import WholeSGDStep

        self.torch = torch
        cfg = trainer.cfg
        net = trainer.module.qnet
        self.m, self.gamma, self.clip, self.group = net.members, cfg.gamma, cfg.grad_clip, trainer.members
        self.lr, self.eps, self.delta, self.rows = cfg.learning_rate, cfg.adam_eps, cfg.huber_delta, cfg.batch_size
        self.updates = 0
        # The whole step in one call: the kernels' parameter order, Adam's state, one minibatch per seed.
        self.member_index = list(range(self.m))
        self.kernel_params = [p.detach().clone() for p in net.whole_step_parameters()]
        self.kernel_target = [t.clone() for t in self.kernel_params]
        self.whole_step = WholeSGDStep.build(net.network, self.kernel_params, self.kernel_target,
                                             [torch.zeros_like(t) for t in self.kernel_params],
                                             [torch.zeros_like(t) for t in self.kernel_params],
                                             [torch.zeros(self.m) for _ in self.kernel_params])
        batches = [self._prepare(trainer) for _ in range(minibatches)]
        self.whole = None
        if self.whole_step is not None:  # CALL minibatches in a row, as one update call hands them over
            self.whole = [[torch.cat(columns, dim=1) for columns in zip(*batches[i:i + CALL])]
                          for i in range(0, minibatches, CALL)]
        else:  # without the kernels: the autograd loop of the net's own passes on torch's ops
            self.online, self.target = copy.deepcopy(net), copy.deepcopy(net).requires_grad_(False)
            self.params = list(self.online.parameters())
            self.opt = torch.optim.Adam(self.params, lr=cfg.learning_rate, eps=cfg.adam_eps, fused=True)
            self.batches = batches

    def _prepare(self, trainer):
        """One minibatch of 64 rows of each seed's replay, shared by its members, sorted by automaton state."""
        torch = self.torch
        rows = [run.replay.gather(run.replay.sample(1, trainer.cfg.batch_size, run.replay_rng)[0])
                for run in trainer.runs]
        col = {k: torch.from_numpy(np.stack([r[k] for r in rows])) for k in rows[0]}
        order = col["automaton"].argsort(dim=1, stable=True)
        take = lambda x: x.gather(1, order if x.dim() == 2 else order.unsqueeze(-1).expand_as(x))  # noqa: E731
        columns = {k: take(v) for k, v in col.items()}
        reward = torch.stack([columns["shaped_reward" if trainer.reward_columns[i % self.group] == "shaped_rewards"
                                      else "reward"][i // self.group] for i in range(self.m)])
        return (columns["state"], columns["automaton"], columns["next_state"], columns["next_automaton"],
                columns["action"], reward, columns["terminated"], torch.ones_like(columns["terminated"],
                                                                                  dtype=torch.float32))

    def update(self, n: int) -> None:
        """``n`` SGD steps of every member: ``CALL`` of them to a whole-step C++ call (as the trainer's update
        calls), else torch's ops (without the kernels)."""
        if self.whole is None:
            self._update_with_torch(n)
            return
        torch = self.torch
        for first in range(0, n, CALL):
            steps = min(CALL, n - first)
            rows = slice(0, steps * self.rows)
            x, automaton, x2, automaton2, action, reward, terminated, weights = (
                t[:, rows] for t in self.whole[(self.updates // CALL) % len(self.whole)])
            self.whole_step(self.member_index, self.group, x, automaton, x2, automaton2, action, reward, terminated,
                            weights, rows_per_step=self.rows, gamma=self.gamma, huber_delta=self.delta,
                            grad_clip=self.clip, lr=self.lr, betas=(0.9, 0.999), eps=self.eps)
            self.updates += steps
            if self.updates % (16 * CALL) == 0:  # a target sync every 1024 env steps at 4 updates per step
                torch._foreach_copy_(self.kernel_target, self.kernel_params)

    def _update_with_torch(self, n: int) -> None:
        torch = self.torch
        for _ in range(n):
            s, q, s2, q2, action, reward, terminated, weights = self.batches[self.updates % len(self.batches)]
            action, terminated, weights = (t.repeat_interleave(self.group, dim=0)  # each member its seed's rows
                                           for t in (action, terminated.float(), weights))
            with torch.no_grad():
                best = self.online(s2, q2).argmax(dim=-1, keepdim=True)
                value = self.target(s2, q2).gather(-1, best).squeeze(-1)
                target = reward + self.gamma * (1 - terminated) * value
            q = self.online(s, q).gather(-1, action.unsqueeze(-1)).squeeze(-1)
            loss = (weights * torch.nn.functional.huber_loss(q, target, reduction="none")).mean(dim=1)
            self.opt.zero_grad(set_to_none=True)
            loss.sum().backward()
            grads = [p.grad for p in self.params]
            norm = torch.stack([torch.linalg.vector_norm(g.reshape(self.m, -1), dim=1) for g in grads]).norm(dim=0)
            scale = (self.clip / (norm + 1e-6)).clamp(max=1.0)
            if bool((scale < 1).any()):
                torch._foreach_mul_(grads, [scale.view((self.m,) + (1,) * (g.dim() - 1)) for g in grads])
            self.opt.step()
            self.updates += 1
            if self.updates % 250 == 0:  # a target sync every 1000 env steps at 4 updates per step
                torch._foreach_copy_(list(self.target.parameters()), [p.detach() for p in self.params])


def adam_with_denormals(trainer, share: float = 0.2, steps: int = 20) -> dict[bool, float]:
    """ms per Adam step of ``trainer``'s optimiser, flush-to-zero off and on, with ``share`` of its moments set to a
    denormal value, as long runs leave them (17-22% in finished 700k office runs: moments of units whose gradient
    stays 0 decay through the denormal range); on copies, zero gradients, the trainer's own state untouched."""
    import torch

    optimizer = trainer.learner.get_optimizer(trainer.learner.module_id)
    params = list(optimizer.param_groups[0]["params"])
    ms = {}
    for flush in (False, True):
        torch.set_flush_denormal(False)  # else writing the denormal value itself stores 0
        gen = torch.Generator().manual_seed(0)
        copies = [p.detach().clone() for p in params]
        avg, avg_sq = ([optimizer.state[p][k].clone() for p in params] for k in ("exp_avg", "exp_avg_sq"))
        for m in (*avg, *avg_sq):
            m[torch.rand(m.shape, generator=gen) < share] = 1e-39
        grads, counts = [torch.zeros_like(p) for p in copies], [torch.tensor(1000.0) for _ in copies]
        torch.set_flush_denormal(flush)
        start = time.thread_time()
        for _ in range(steps):
            torch._fused_adam_(copies, grads, avg, avg_sq, [], counts, lr=1e-3, beta1=0.9, beta2=0.999,
                               weight_decay=0.0, eps=1e-8, amsgrad=False, maximize=False, grad_scale=None,
                               found_inf=None)
        ms[flush] = 1000 * (time.thread_time() - start) / steps
    torch.set_flush_denormal(True)  # as torch_setup leaves it
    return ms


def fig6_trials(batch_seeds: int | None = None) -> list[tuple[bool, int, int]]:
    """The deep trials of ``reproduce fig6`` in the order Tune starts them: (shaped, seeds trained together, env
    steps per seed), from ``experiments/fig6/*.yaml`` as they are (their ``batch_seeds``) or with ``batch_seeds``.
    Its tabular runs (seconds) are left out."""
    experiments = [exp if batch_seeds is None else replace(exp, batch_seeds=batch_seeds)
                   for exp in figure_experiments("fig6", "outputs")]
    trials = []
    for group in group_runs([(exp, seed) for exp in experiments for seed in exp.run_seeds], CORES):
        deep = [level for level in group[0][0].levels if level.algorithm.kind == "dqn"]
        if deep:
            trials.append((deep[-1].shaping is not None, len(group), deep[-1].algorithm.total_steps))
    return trials


def _fig6_hours(rates: dict[tuple[bool, int], float], trials: list[tuple[bool, int, int]]) -> float:
    """Wall time of Fig. 6 on ``CORES`` cores from env steps/s per seed (``rates[(shaped, seeds per trial)]``): the
    ``trials`` (:func:`fig6_trials`) in their order, each on the core free first, as Tune's queue places them."""
    cores = [0.0] * CORES
    for shaped, seeds, steps in trials:
        cores[cores.index(min(cores))] += steps / rates[(shaped, seeds)]
    return max(cores) / 3600


def _label(key: tuple[str, str, bool, int]) -> str:
    network, ratio, shaped, seeds = key
    what = f"ours, {seeds} {'' if shaped else 'plain '}seed{'s batched' if seeds > 1 else ''}"
    return f"{network}: {what}" + (", reference's ratio" if ratio == "reference" else "")


def bench_dqn(env_steps: int = 600, rounds: int = 5, verbose: bool = True, replay: Path | None = None,
              networks: tuple[str, ...] = NETWORKS) -> dict:
    """Measure, for each of ``networks`` in the same interleaved rounds: ours at the paper's ratio (alone and 5 seeds
    batched, shaped and plain) and the floor of ours batched; the whole loop at the reference's ratio (1 plain seed)
    and its SGD-only floor. ``env_steps`` per configuration at the paper's ratio (lockstep steps for a batch; the loop
    at the reference's ratio makes 25 times as many, at least two episodes' worth a round, so that every round has
    an update call), in ``rounds`` rounds. ``replay``: a deep run directory whose seeds' latest replay buffers every
    configuration trains on (:func:`load_replays`) instead of its first 1000 steps. Prints as it goes; returns the
    figures per network."""
    from multinav.rllib.policy import torch_setup
    from multinav.rllib.per_state import implementation

    checkpoints = replay_checkpoints(replay) if replay is not None else None
    replays = read_replays(checkpoints) if checkpoints is not None else None
    torch_setup()
    say = print if verbose else (lambda *a, **k: None)
    tmp = Path(tempfile.mkdtemp(prefix="multinav-bench-"))
    # Fig. 6 as its configs queue it, as one trial per arm and as one seed per trial: every trial size they need,
    # and always 1 and 5 seeds (the speedup), whatever experiments/fig6 in the working directory says.
    schedules = {"configs": fig6_trials(), "one trial per arm": fig6_trials(SEEDS),
                 "one seed per trial": fig6_trials(1)}
    sizes = sorted({1, SEEDS} | {seeds for trials in schedules.values() for _, seeds, _ in trials})
    batched = {network: (network, "paper", True, SEEDS) for network in networks}
    loops = {network: (network, "reference", False, 1) for network in networks}
    keys = [(network, "paper", shaped, seeds) for network in networks for shaped in (True, False) for seeds in sizes]
    configs = {key: None for key in [*keys, *loops.values()]}
    say(f"bench dqn: office task, network {' and '.join(networks)}, the paper's ratio (16 SGD steps of 64 every 4 "
        f"env steps) and the reference's (16 after each episode), CPU time of this process")
    for key in configs:
        start = time.perf_counter()
        configs[key] = _trainer(key[2], key[3], tmp / "-".join(map(str, key)), key[0], key[1])
        if replays is not None:
            load_replays(configs[key], replays)
        say(f"  built {_label(key)} ({configs[key].module.qnet.members} members, replay filled) in "
            f"{time.perf_counter() - start:.1f} s")
    states = automaton_states_per_minibatch(configs[batched[networks[0]]])
    source = "the first 1000 steps of each seed" if checkpoints is None else \
        f"{replay} ({', '.join(f'{c.parents[2].name} {c.name}' for c in checkpoints)})"
    say(f"  replay: {source}; {states:.1f} automaton states per minibatch")
    say(f"  Q-nets: {implementation()}")
    floors = {key: Floor(configs[key]) for key in [*batched.values(), *loops.values()]}
    width = max(len(_label(key)) for key in configs)
    totals = {key: [0.0, 0, 0] for key in configs}  # CPU seconds, env steps (per seed), member-updates
    floor_totals = {key: [0.0, 0] for key in floors}  # CPU seconds, member-updates
    paired = {key: [] for key in floors}  # per round: the floor's speed over ours, the floor timed on both sides
    per_round = max(env_steps // rounds, 4)
    round_steps = {key: per_round if key[1] == "paper" else max(25 * per_round, 2 * TIME_LIMIT) for key in configs}
    # A floor does about its configuration's SGD steps of a round (at the reference's ratio: an update call per
    # episode at the time limit, the fewest), half on either side of it.
    floor_steps = {key: 4 * per_round if key[1] == "paper" else CALL * (round_steps[key] // TIME_LIMIT)
                   for key in floors}

    def time_floor(key, n: int) -> float:
        start = time.thread_time()
        floors[key].update(n)
        spent = time.thread_time() - start
        floor_totals[key][0] += spent
        floor_totals[key][1] += n * floors[key].m
        return spent

    for r in range(rounds):
        for key, trainer in configs.items():
            n = floor_steps.get(key, 0)
            floor_spent = time_floor(key, n // 2) if key in floors else 0.0
            members = trainer.module.qnet.members
            sgd0, step0 = trainer.learner.num_sgd_steps[0], trainer.runs[0].step
            start = time.thread_time()
            trainer.train_until(step0 + round_steps[key])
            spent = time.thread_time() - start
            updates = (trainer.learner.num_sgd_steps[0] - sgd0) * members
            totals[key] = [totals[key][0] + spent, totals[key][1] + round_steps[key], totals[key][2] + updates]
            say(f"  round {r + 1}/{rounds} {_label(key):<{width}} "
                f"{round_steps[key] * len(trainer.runs) / spent:7.1f} env steps/s, "
                f"{1000 * spent / updates:.3f} ms per member-update")
            if key in floors:
                floor_spent += time_floor(key, n - n // 2)
                paired[key].append((floor_spent / (n * floors[key].m)) / (spent / updates))
                say(f"  round {r + 1}/{rounds} {'  its floor (plain loop)':<{width}} {'':>22} "
                    f"{1000 * floor_spent / (n * floors[key].m):.3f} ms per member-update, timed on both sides: "
                    f"{100 * paired[key][-1]:.0f}% of it for ours")
    ms = {key: 1000 * t[0] / t[2] for key, t in totals.items()}
    floor_ms = {key: 1000 * t[0] / t[1] for key, t in floor_totals.items()}
    rate = {key: t[1] / t[0] for key, t in totals.items()}  # env steps/s per seed
    # The share of the floor is the median over rounds of the ratio measured within a round: the machine's speed
    # drifts over seconds by more than our loop and the floor differ (0.17-0.27 ms per member-update between the
    # rounds of one run, idle), and the floor timed on both sides of ours sees the same machine as ours.
    share = {key: float(np.median(ratios)) for key, ratios in paired.items()}
    per_trial = " + ".join(str(seeds) for shaped, seeds, _ in schedules["configs"] if shaped)  # the shaped arm's
    arms = " + ".join(f"{sum(n for sh, n, _ in schedules['configs'] if sh == shaped)} x {steps // 1000}k "
                      f"{'shaped with 2 members' if shaped else 'plain'}"
                      for shaped, steps in dict((sh, st) for sh, _, st in schedules["configs"]).items())
    say("")
    for key in configs:
        seeds = key[3]
        say(f"{_label(key):<{width}} ({configs[key].module.qnet.members:>2} members): {rate[key] * seeds:7.1f} "
            f"env steps/s"
            f"{' (summed over seeds)' if seeds > 1 else '':<20}, {ms[key]:.3f} ms per member-update")
    figures: dict = {"automaton_states_per_minibatch": states}
    for network in networks:
        solo, both, loop = (network, "paper", True, 1), batched[network], loops[network]
        speedup = rate[both] * SEEDS / rate[solo]
        hours = {name: _fig6_hours({(sh, n): rate[(network, "paper", sh, n)] for sh in (True, False) for n in sizes},
                                   trials) for name, trials in schedules.items()}
        say(f"{network}: ours batched / ours alone: {speedup:.2f}x env steps/s summed over seeds; "
            f"{ms[solo] / ms[both]:.2f}x less time per member-update")
        say(f"{network}: Fig. 6 at the paper's ratio on {CORES} cores ({arms}), projected from this CPU time: "
            f"{hours['configs']:.1f} h as experiments/fig6 queues it (trials of {per_trial} seeds "
            f"per arm), {hours['one trial per arm']:.1f} h with batch_seeds {SEEDS} (one trial per arm), "
            f"{hours['one seed per trial']:.1f} h one seed per trial")
        adam = adam_with_denormals(configs[both])
        say(f"{network}: Adam step of the 5 seeds batched with 20% of its moments denormal (as finished 700k runs "
            f"leave them): {adam[False]:.2f} ms without flushing denormals, {adam[True]:.2f} ms flushed (torch_setup)")
        sgd_per_step = totals[loop][2] / floors[loop].m / totals[loop][1]
        floor_rate = 1 / (floor_ms[loop] / 1000 * floors[loop].m * sgd_per_step)  # env steps/s if only SGD ran
        figures[network] = {
            "ms_per_member_update": {_label(key): ms[key] for key in configs if key[0] == network},
            "env_steps_per_s_per_seed": {_label(key): rate[key] for key in configs if key[0] == network},
            "speedup": speedup, "floor_ms_per_member_update": floor_ms[both], "floor_share": share[both],
            "floor_share_per_round": paired[both], "fig6_hours": hours, "adam_ms_denormal": adam,
            "loop": {"env_steps_per_s": rate[loop], "floor_env_steps_per_s": floor_rate, "floor_share": share[loop],
                     "floor_share_per_round": paired[loop], "sgd_steps_per_env_step": sgd_per_step,
                     "overhead_us_per_env_step": 1e6 * (1 / rate[loop] - 1 / floor_rate),
                     "run_minutes": RUN_STEPS / rate[loop] / 60}}
    say("")
    say(f"per member-update at the paper's ratio, {SEEDS} shaped seeds batched "
        f"({configs[batched[networks[0]]].module.qnet.members} members):")
    say(f"{'network':<10} {'ours ms':>8} {'floor ms':>9} {'share of the floor':>19}  (median of {rounds} rounds, "
        f"their range; from the totals)")
    for network in networks:
        key = batched[network]
        say(f"{network:<10} {ms[key]:8.3f} {floor_ms[key]:9.3f} {100 * share[key]:18.0f}%  "
            f"({100 * min(paired[key]):.0f}-{100 * max(paired[key]):.0f}%; {100 * floor_ms[key] / ms[key]:.0f}%)")
    if len(networks) == 2:
        paper, reference = batched["paper"], batched["reference"]
        say(f"reference / paper: {ms[reference] / ms[paper]:.2f}x the time per member-update of ours, "
            f"{floor_ms[reference] / floor_ms[paper]:.2f}x the floor's")
    say("")
    say(f"the whole loop at the reference's ratio ({CALL} SGD steps of 64 after each episode; training only, no "
        f"evaluations or checkpoints), 1 plain seed:")
    say(f"{'network':<10} {'env steps/s':>11} {'SGD-only floor':>14} {'share':>6} {'overhead/step':>13} "
        f"{'SGD/env step':>12} {f'{RUN_STEPS // 1000}k-step run':>13}")
    for network in networks:
        loop = figures[network]["loop"]
        say(f"{network:<10} {loop['env_steps_per_s']:11.0f} {loop['floor_env_steps_per_s']:14.0f} "
            f"{100 * loop['floor_share']:5.0f}% {loop['overhead_us_per_env_step']:10.1f} µs "
            f"{loop['sgd_steps_per_env_step']:12.3f} {loop['run_minutes']:9.1f} min")
    return figures


if __name__ == "__main__":  # pragma: no cover
    bench_dqn()
