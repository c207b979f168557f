"""Scale-out on Ray (the ``[ray]`` extra: ``pip install 'sb3-policysearch[ray]'``).

- :class:`RayPopulationEvaluator`: the episodic algorithms' generations played on Ray workers, with the local
  evaluator's results for the same seeds (``CMAES(..., population_evaluator=RayPopulationEvaluator(8))``).

``import sb3_policysearch`` never imports this package (nor Ray); Ray itself is imported when an evaluator is made.
"""

from sb3_policysearch.distributed.evaluator import RayPopulationEvaluator, WorkerLostError
from sb3_policysearch.distributed.vec_env import RayVecEnv

__all__ = ["RayPopulationEvaluator", "RayVecEnv", "WorkerLostError"]
