"""The rooms environments of the hierarchy (abstract, grid, continuous) and their tasks.

Importing this package (or :mod:`multinav`) registers the multinav ids with gymnasium (Ray registration:
:func:`register_envs`).
"""

from multinav.envs.registration import register_envs

register_envs(with_ray=False)
