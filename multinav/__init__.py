"""multinav: reward shaping from a hierarchy of abstractions (Cipollone et al., AAAI 2023) on Ray RLlib and Tune."""

__version__ = "0.1.0"
