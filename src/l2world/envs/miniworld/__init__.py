"""MiniWorld (Farama Foundation) as a second visual domain: its own room-and-corridor envs driven
through Gymnasium, a stable id per environment, and a room-graph oracle (docs/miniworld.md).

Optional: ``pip install -e .[miniworld]``. ``load_miniworld()`` imports it headless (pyglet's
EGL path through Mesa, no X server); nothing else in l2world imports MiniWorld.
"""

from __future__ import annotations

from l2world.envs.errors import EnvError

EXTRA_HINT = "pip install -e .[miniworld]"


class MiniWorldMissing(EnvError):
    """The optional ``miniworld`` extra is not installed."""


class MiniWorldUnavailable(EnvError):
    """MiniWorld is installed but cannot open a headless OpenGL context here."""


def load_miniworld():
    """The imported ``miniworld`` module, headless; a one-line error if it cannot be had."""
    try:
        import pyglet
    except ImportError:
        raise MiniWorldMissing(f"the miniworld domain needs the extra: {EXTRA_HINT}") from None
    # must precede `import miniworld`: it opens its shadow GL window at import of pyglet.gl
    pyglet.options["headless"] = True
    try:
        import miniworld
    except ImportError:
        raise MiniWorldMissing(f"the miniworld domain needs the extra: {EXTRA_HINT}") from None
    except Exception as e:  # pyglet raises its own classes when EGL is absent
        raise MiniWorldUnavailable(f"miniworld: no headless OpenGL (EGL) context: "
                                   f"{type(e).__name__}: {e}") from None
    _probe_context(pyglet)
    return miniworld


_CONTEXT_OK = False


def _probe_context(pyglet) -> None:
    """Open and close a hidden 1x1 window once, as MiniWorld's envs do at construction, so that
    a machine without EGL gets MiniWorldUnavailable here and not a pyglet traceback later."""
    global _CONTEXT_OK
    if _CONTEXT_OK:
        return
    try:
        pyglet.window.Window(width=1, height=1, visible=False).close()
    except Exception as e:
        raise MiniWorldUnavailable(f"miniworld: no headless OpenGL (EGL) context: "
                                   f"{type(e).__name__}: {e}") from None
    _CONTEXT_OK = True
