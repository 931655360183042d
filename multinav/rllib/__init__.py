"""The deep level: active/passive Dueling Double DQN on RLlib's new API stack (RLModule + Learner).

``config`` (no Ray or torch import), ``seeds`` (the level's random streams), ``checkpoints`` (their layout,
integrity and which one a resume takes; no torch), ``module`` (the stacked Q-network RLModule), ``learner`` (the
TorchLearner that trains both members on one replayed batch), ``replay`` (flat numpy prioritised replay),
``policy`` (a checkpoint's greedy policy, ``test``'s episodes), ``level`` (the trainer: sampling, updates,
evaluation, saving and restoring), ``algorithm`` (Algorithm 1 as an RLlib ``Algorithm``:
:class:`ActivePassiveDQNConfig`, :class:`ActivePassiveDQN`, registered with Tune by name), ``batch`` (``run_level``:
seeds trained together) and ``bench``. The two algorithm classes are imported on first use, so
``import multinav.rllib.config`` stays Ray-free.
"""

_ALGORITHM_NAMES = ("ActivePassiveDQN", "ActivePassiveDQNConfig")


def __getattr__(name: str):
    if name in _ALGORITHM_NAMES:
        from multinav.rllib import algorithm

        return getattr(algorithm, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
