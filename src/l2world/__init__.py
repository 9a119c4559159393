"""l2world: in-context learning of world models.

Importing the package registers its Gymnasium environments (``l2world/RandomCartPole-v0``).
"""

__version__ = "0.1.0"

from l2world.envs import register_envs as _register_envs

_register_envs()
