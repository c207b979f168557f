"""sb3_policysearch: policy search (episodic and action-based) for Stable-Baselines3."""

from sb3_policysearch.common.checkpoint import load_checkpoint
from sb3_policysearch.envs import register_envs
from sb3_policysearch.episodic import CEM, CMAES, MORE, PGPE, PI2CMA, REPS, RWR, SNES, TRCMAES, XNES, EpisodicAlgorithm
from sb3_policysearch.gpomdp import GPOMDP
from sb3_policysearch.moto import MOTO
from sb3_policysearch.nac import NAC
from sb3_policysearch.policies import (
    GoalErrorPolicy,
    LinearGaussianPolicy,
    LinearPolicy,
    TimeVaryingLinearGaussianPolicy,
)
from sb3_policysearch.registry import ALGORITHMS, register_algorithm
from sb3_policysearch.reinforce import REINFORCE
from sb3_policysearch.trpo import TRPO
from sb3_policysearch.version import __version__

for _algorithm in (CEM, CMAES, GPOMDP, MORE, MOTO, NAC, PGPE, PI2CMA, REINFORCE, REPS, RWR, SNES, TRCMAES, TRPO, XNES):
    register_algorithm(_algorithm)
register_envs()

__all__ = [
    "ALGORITHMS",
    "CEM",
    "CMAES",
    "GPOMDP",
    "MORE",
    "MOTO",
    "NAC",
    "PGPE",
    "PI2CMA",
    "REINFORCE",
    "REPS",
    "RWR",
    "SNES",
    "TRCMAES",
    "TRPO",
    "XNES",
    "EpisodicAlgorithm",
    "GoalErrorPolicy",
    "LinearGaussianPolicy",
    "LinearPolicy",
    "TimeVaryingLinearGaussianPolicy",
    "__version__",
    "load_checkpoint",
    "register_algorithm",
]
