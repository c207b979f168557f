"""Policies of sb3_policysearch."""

from sb3_policysearch.policies.actor_spec import ActorSpec
from sb3_policysearch.policies.goal import GoalErrorPolicy
from sb3_policysearch.policies.linear import LinearPolicy
from sb3_policysearch.policies.linear_gaussian import LinearGaussianPolicy

__all__ = ["ActorSpec", "GoalErrorPolicy", "LinearGaussianPolicy", "LinearPolicy"]
