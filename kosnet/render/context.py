"""The process-wide headless OpenGL context (moderngl on EGL).

One GL context per process (PITFALLS: Rendering). It is created lazily on first use and shared by
every :class:`~kosnet.render.Renderer`; each renderer owns only its framebuffers. Worker pools that
render should use the ``spawn`` start method so that no context crosses a ``fork``.
"""

from __future__ import annotations

import logging
import threading
from typing import Any

from kosnet.errors import RenderError

__all__ = ["get_context", "context_info"]

_log = logging.getLogger(__name__)

# The single context of this process and the lock that guards its creation. A failed creation is
# remembered as its error so that every later call fails fast with the same message.
_CONTEXT: Any = None
_CONTEXT_ERROR: RenderError | None = None
_LOCK = threading.Lock()


def _create_standalone_context() -> Any:
    """The context factory (a seam for tests of the failure path)."""
    import moderngl

    return moderngl.create_standalone_context(backend="egl", require=330)


def get_context() -> Any:
    """The process's moderngl context, created on first call.

    Returns:
        a ``moderngl.Context`` (OpenGL >= 3.3 core) on EGL: Mesa llvmpipe on a CPU-only machine, the
        GPU driver where there is one.

    Raises:
        RenderError: when moderngl is missing or no EGL context can be made (no libEGL, no driver).
    """
    global _CONTEXT, _CONTEXT_ERROR
    if _CONTEXT is not None:
        return _CONTEXT
    with _LOCK:
        if _CONTEXT is not None:
            return _CONTEXT
        if _CONTEXT_ERROR is not None:
            raise _CONTEXT_ERROR
        try:
            ctx = _create_standalone_context()
        except ImportError as err:
            _CONTEXT_ERROR = RenderError(
                f"render.context: expected the moderngl package, found it missing ({err})",
                field="render.context",
            )
            raise _CONTEXT_ERROR from err
        except Exception as err:  # moderngl raises a plain Exception when EGL fails
            _CONTEXT_ERROR = RenderError(
                "render.context: expected a headless OpenGL 3.3 context from "
                "moderngl.create_standalone_context(backend='egl'), found an error: "
                f"{type(err).__name__}: {err}. Install libEGL and Mesa (llvmpipe) or a GPU driver",
                field="render.context",
            )
            raise _CONTEXT_ERROR from err
        # Released GL objects follow Python's garbage collection, so cache eviction frees memory.
        ctx.gc_mode = "auto"
        _log.info("OpenGL context: %s, %s", ctx.info.get("GL_RENDERER"), ctx.info.get("GL_VERSION"))
        _CONTEXT = ctx
        return ctx


def context_info() -> dict[str, str]:
    """Renderer, vendor and version strings of the process's context (creating it if needed)."""
    info = get_context().info
    return {k: str(info.get(k, "")) for k in ("GL_RENDERER", "GL_VENDOR", "GL_VERSION")}
