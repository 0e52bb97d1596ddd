"""Choose MuJoCo's OpenGL backend for headless ``rgb_array`` rendering, before MuJoCo is imported.

MuJoCo reads ``MUJOCO_GL`` once, when ``mujoco`` is first imported, and by default renders through GLFW,
which needs a display. :func:`choose_gl_backend` runs when :mod:`decomp_gym.envs` is imported (that is,
with ``import decomp_gym``, before any env module imports ``mujoco``). It changes nothing when
``MUJOCO_GL`` is set, on a machine with a display, or off Linux; otherwise it sets ``MUJOCO_GL`` to
``egl`` when an EGL library is installed, else to ``osmesa`` when OSMesa is, and sets
``PYOPENGL_PLATFORM`` to match when that is unset.
"""

from __future__ import annotations

import ctypes.util
import os
import platform
import sys

__all__ = ["choose_gl_backend"]


def _has_display(environ) -> bool:
    return bool(environ.get("DISPLAY") or environ.get("WAYLAND_DISPLAY"))


def choose_gl_backend(environ=None, find_library=ctypes.util.find_library) -> str | None:
    """Set ``MUJOCO_GL`` (and ``PYOPENGL_PLATFORM``) for a headless Linux machine, if unset.

    Parameters
    ----------
    environ : mapping, optional
        The environment to read and update; ``os.environ`` by default.
    find_library : callable
        ``ctypes.util.find_library``, or a stand-in for tests.

    Returns
    -------
    str or None
        The backend set now (``"egl"`` or ``"osmesa"``), or None when nothing was changed (already set,
        a display is present, not Linux, mujoco already imported, or no offscreen library found).
    """
    environ = os.environ if environ is None else environ
    if environ.get("MUJOCO_GL") or platform.system() != "Linux" or _has_display(environ):
        return None
    if environ is os.environ and "mujoco" in sys.modules:
        return None  # too late: mujoco has read MUJOCO_GL already
    for backend, library in (("egl", "EGL"), ("osmesa", "OSMesa")):
        if find_library(library):
            environ["MUJOCO_GL"] = backend
            environ.setdefault("PYOPENGL_PLATFORM", backend)
            return backend
    return None
