"""The MetaMorph tasks (flat terrain, variable terrain, obstacles, cylinders, escape bowl) on the
padded template, pure JAX: see ``core`` (API), ``observations`` (token layout, heightmap),
``terrain`` (on-device terrain generation). Command line: ``python -m mmjax.envs rollout``."""

from mmjax.envs.core import TASKS, Env, EnvConfig, EnvState, Obs, make_env, template_for
from mmjax.envs.observations import HFIELD_DIM, TOKEN_DIM, TOKEN_SLICES

__all__ = ["TASKS", "Env", "EnvConfig", "EnvState", "Obs", "make_env", "template_for", "HFIELD_DIM", "TOKEN_DIM",
           "TOKEN_SLICES"]
