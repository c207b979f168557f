"""Policies of sb3_policysearch."""

from sb3_policysearch.policies.goal import GoalErrorPolicy
from sb3_policysearch.policies.linear import LinearPolicy

__all__ = ["GoalErrorPolicy", "LinearPolicy"]
