"""MOTO: model-free trajectory optimisation with per-time-step information-theoretic bounds."""

from sb3_policysearch.moto.moto import MOTO

__all__ = ["MOTO"]
