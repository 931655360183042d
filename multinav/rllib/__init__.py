"""The deep level: active/passive Dueling Double DQN on RLlib's new API stack (RLModule + Learner).

``config`` (no Ray or torch import), ``module`` (the stacked Q-network RLModule), ``learner`` (the TorchLearner that
trains both members on one replayed batch), ``replay`` (flat numpy prioritised replay), ``level`` (the training
loop, evaluation, checkpoints, ``run_level``/``load_policy``/``test_episodes``) and ``bench``.
"""
