"""The error class of bad input to an environment: a task, config value, name or action."""

from l2world.errors import L2WorldError


class EnvError(L2WorldError, ValueError):
    """A value an env, task, sampler or scope cannot use; a ValueError too, so that callers
    catching ValueError keep working. Shape contracts of the low-level array functions
    (``render_batch``, the vectorised cart-pole) stay plain ValueError: only a bug reaches them."""
