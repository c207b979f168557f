"""Episodic (parameter-space) policy search around any SB3 policy."""

from sb3_policysearch.episodic.actor import ActorParameters, ActorSpec, BatchedActor
from sb3_policysearch.episodic.base import EpisodicAlgorithm
from sb3_policysearch.episodic.cem import CEM
from sb3_policysearch.episodic.pgpe import PGPE

__all__ = ["CEM", "PGPE", "ActorParameters", "ActorSpec", "BatchedActor", "EpisodicAlgorithm"]
