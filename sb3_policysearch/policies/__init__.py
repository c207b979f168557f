"""Policies of sb3_policysearch."""

from sb3_policysearch.policies.actor_spec import ActorSpec
from sb3_policysearch.policies.dmp import DMPPolicy
from sb3_policysearch.policies.goal import GoalErrorPolicy
from sb3_policysearch.policies.linear import LinearPolicy
from sb3_policysearch.policies.linear_gaussian import LinearGaussianPolicy
from sb3_policysearch.policies.mean_embedding import MeanEmbeddingExtractor
from sb3_policysearch.policies.promp import ProMPPolicy
from sb3_policysearch.policies.time_indexed import TimeIndexedPolicy
from sb3_policysearch.policies.time_varying import TimeVaryingLinearGaussianPolicy

__all__ = [
    "ActorSpec",
    "DMPPolicy",
    "GoalErrorPolicy",
    "LinearGaussianPolicy",
    "LinearPolicy",
    "MeanEmbeddingExtractor",
    "ProMPPolicy",
    "TimeIndexedPolicy",
    "TimeVaryingLinearGaussianPolicy",
]
