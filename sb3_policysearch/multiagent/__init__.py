"""Multi-agent tasks through parameter sharing (PettingZoo ``ParallelEnv`` -> SB3 ``VecEnv``), and the swarm tasks
(:mod:`sb3_policysearch.multiagent.envs`)."""

from sb3_policysearch.common.padding import ActiveRolloutBuffer, PaddingMaskCallback
from sb3_policysearch.multiagent.parameter_sharing import ActiveVecMonitor, ParameterSharingVecEnv

__all__ = ["ActiveRolloutBuffer", "ActiveVecMonitor", "PaddingMaskCallback", "ParameterSharingVecEnv"]
