"""Multi-agent tasks through parameter sharing (PettingZoo ``ParallelEnv`` -> SB3 ``VecEnv``)."""

from sb3_policysearch.multiagent.parameter_sharing import ParameterSharingVecEnv

__all__ = ["ParameterSharingVecEnv"]
