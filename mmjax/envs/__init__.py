"""The MetaMorph tasks (flat terrain, variable terrain, obstacles, cylinders, escape bowl) on the
padded template, pure JAX: see ``core`` (API), ``observations`` (token layout, heightmap),
``terrain`` (on-device terrain generation), ``augment`` (DFS-order augmentation) and ``toy``
(a stand-in env without physics, for tests of the trainer). Command line:
``python -m mmjax.envs rollout``."""

from mmjax.config import TASKS, EnvConfig
from mmjax.envs.core import Env, EnvError, EnvState, Obs, draw_robots, make_env, template_for
from mmjax.envs.observations import HFIELD_DIM, TOKEN_DIM, TOKEN_SLICES

__all__ = ["TASKS", "Env", "EnvConfig", "EnvError", "EnvState", "Obs", "draw_robots", "make_env", "template_for",
           "HFIELD_DIM", "TOKEN_DIM", "TOKEN_SLICES"]
