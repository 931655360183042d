"""multinav: reward shaping from a hierarchy of abstractions (Cipollone et al., AAAI 2023) on Ray RLlib and Tune.

Importing multinav registers its gymnasium ids (``multinav/Rooms8Grid-v0``, ...; see
:mod:`multinav.envs.registration`), as ``import minigrid`` does; ``gymnasium.make("multinav:multinav/Rooms8Grid-v0")``
imports it for you. :func:`potential_from_run` gives the potential of a finished run's level for any learner.
"""

__version__ = "0.1.0"

from multinav.envs import register_envs  # noqa: E402  (registers the gymnasium ids)
from multinav.run_potential import potential_from_run  # noqa: E402
from multinav.shaping import ShapedReward  # noqa: E402

__all__ = ["ShapedReward", "potential_from_run", "register_envs"]
