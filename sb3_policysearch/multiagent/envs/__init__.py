"""The swarm tasks as PettingZoo ``ParallelEnv`` modules: ``edge_v0``, ``chain_v0`` and ``push_v0`` (the lecture's
swarm tasks), ``rendezvous_v0`` and ``pursuit_evasion_v0`` (Hüttenrauch, Šošić & Neumann, JMLR 2019), each with
``parallel_env(n_agents=..., max_cycles=..., render_mode=..., observation=...)``.

Import a module to build its env (``from sb3_policysearch.multiagent.envs import edge_v0``); PettingZoo is needed
(the ``multiagent`` extra).
"""

__all__ = ["chain_v0", "edge_v0", "pursuit_evasion_v0", "push_v0", "rendezvous_v0"]
