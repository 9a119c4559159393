"""Bad input to an env raises EnvError: an L2WorldError (the CLI prints it as one line) that is
also a ValueError (library callers catching ValueError keep working), naming the value."""

import numpy as np
import pytest

from l2world.envs.cartpole.env import CartPoleParams, RandomCartPoleEnv
from l2world.envs.cartpole.scopes import get_scope, sample_params
from l2world.envs.errors import EnvError
from l2world.envs.maze import DynamicsConfig, Maze3DEnv, MazeSamplerConfig, MazeTask, sample_task
from l2world.envs.maze.oracle import behaviour_action
from l2world.envs.maze.render import render_batch
from l2world.envs.maze.textures import make_textures
from l2world.errors import L2WorldError


def blank(task, textures, poses, resolution):
    return np.zeros((len(poses), resolution, resolution, 3), dtype=np.uint8)


BAD_INPUT = {
    "resolution": (lambda: Maze3DEnv(resolution=16, render_fn=blank), "16"),
    "render_mode": (lambda: Maze3DEnv(resolution=32, render_mode="human", render_fn=blank),
                    "'human'"),
    "sampler n": (lambda: MazeSamplerConfig(n=4), "got 4"),
    "dynamics": (lambda: DynamicsConfig(dt=0.0), "dt=0.0"),
    "task keys": (lambda: MazeTask.from_dict({**sample_task(seed=0).to_dict(), "colour": 1}),
                  "colour"),
    "textures": (lambda: make_textures(n=0, size=32), "n=0"),
    "noise": (lambda: behaviour_action(0, 1.5, np.random.default_rng(0)), "1.5"),
    "scope name": (lambda: get_scope("scope99"), "scope99"),
    "scope n": (lambda: sample_params("scope1", -2, np.random.default_rng(0)), "-2"),
    "cart-pole param": (lambda: CartPoleParams(gravity=-9.8), "-9.8"),
    "cart-pole render_mode": (lambda: RandomCartPoleEnv(render_mode="human"), "'human'"),
}


@pytest.mark.parametrize("case", sorted(BAD_INPUT))
def test_bad_values_raise_env_error_naming_the_value(case):
    make, fragment = BAD_INPUT[case]
    with pytest.raises(EnvError) as err:
        make()
    assert isinstance(err.value, L2WorldError) and isinstance(err.value, ValueError)
    assert fragment in str(err.value)


def test_bad_action_is_env_error():
    env = Maze3DEnv(resolution=32, render_fn=blank)
    env.reset(seed=0)
    with pytest.raises(EnvError, match="got 17"):
        env.step(17)


def test_low_level_shape_contracts_stay_plain_value_errors():
    """A wrong array shape inside render_batch is a caller's bug: not reported as bad input."""
    with pytest.raises(ValueError) as err:
        render_batch(np.zeros((2, 5, 4)), None, None, None, None, None, None, None, None, None,
                     make_textures(n=3, size=8), np.zeros((2, 3)), 32, 32)
    assert not isinstance(err.value, L2WorldError)
