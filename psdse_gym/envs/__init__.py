"""Gymnasium environments: `DSEEnv`, the native `DSEVectorEnv`, their detailed-dynamics
counterparts, samplers and registration."""

from psdse_gym.envs.detailed.env import DetailedDSEEnv, DetailedDSEVectorEnv
from psdse_gym.envs.dse_env import DSEEnv
from psdse_gym.envs.config import EnvConfig
from psdse_gym.envs.engine import EpisodeEngine
from psdse_gym.envs.registration import DETAILED_TASK_IDS, ENV_IDS, TASK_IDS, register_envs
from psdse_gym.envs.tasks import DETAILED_SYSTEMS, SYSTEMS, TASKS, Task, task_ids
from psdse_gym.envs.sampler import FixedScenario, ModelError, ScenarioSampler, tripable_branches
from psdse_gym.envs.vector_env import DSEVectorEnv
from psdse_gym.envs.view import EstimatorView

__all__ = [
    "DETAILED_SYSTEMS", "DETAILED_TASK_IDS", "DSEEnv", "DSEVectorEnv", "DetailedDSEEnv", "DetailedDSEVectorEnv",
    "ENV_IDS", "EnvConfig", "EpisodeEngine", "EstimatorView", "FixedScenario", "ModelError", "SYSTEMS",
    "ScenarioSampler", "TASKS", "TASK_IDS", "Task", "register_envs", "task_ids", "tripable_branches",
]
