"""Random cart-poles: the Gymnasium env (``env``), vectorised stepping (``vector``), the
parameter scopes (``scopes``) and the per-task LQR expert (``expert``)."""

from l2world.envs.cartpole.env import (
    PARAM_NAMES,
    CartPoleParams,
    RandomCartPoleEnv,
    cartpole_step,
    cartpole_terminated,
    check_params,
    params_env_id,
)
from l2world.envs.cartpole.expert import behaviour_action, expert_action, lqr_gains
from l2world.envs.cartpole.scopes import SCOPES, Scope, get_scope, in_scope, sample_params
from l2world.envs.cartpole.vector import VectorCartPole

__all__ = [
    "PARAM_NAMES", "SCOPES", "CartPoleParams", "RandomCartPoleEnv", "Scope", "VectorCartPole",
    "behaviour_action", "cartpole_step", "cartpole_terminated", "check_params", "expert_action",
    "get_scope", "in_scope", "lqr_gains", "params_env_id", "sample_params",
]
