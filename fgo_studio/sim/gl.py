"""Headless OpenGL backend choice for MuJoCo: EGL by default, OSMesa as a fallback.

MuJoCo reads ``MUJOCO_GL`` when ``mujoco`` first creates a GL context, so call
:func:`ensure_headless_gl` before building an env that renders.
"""

from __future__ import annotations

import os

from fgo_studio.errors import ConfigError

_CHECKED: str | None = None


def ensure_headless_gl() -> str:
    """Set ``MUJOCO_GL``/``PYOPENGL_PLATFORM`` (default ``egl``) and check that a context opens.

    If EGL cannot open a context and ``MUJOCO_GL`` was not set by the user, fall back to
    ``osmesa``. Returns the backend in use; raises ``ConfigError`` when none works.
    """
    global _CHECKED
    if _CHECKED is not None:
        return _CHECKED
    user_choice = "MUJOCO_GL" in os.environ
    backend = os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    candidates = [backend] if user_choice else [backend, "osmesa"]
    errors = []
    for b in candidates:
        os.environ["MUJOCO_GL"] = b
        os.environ["PYOPENGL_PLATFORM"] = b
        try:
            import mujoco

            ctx = mujoco.GLContext(8, 8)
            ctx.make_current()
            ctx.free()
            _CHECKED = b
            return b
        except Exception as e:  # noqa: BLE001 - report every backend's failure
            errors.append(f"{b}: {e}")
    raise ConfigError(
        "no headless OpenGL backend works for MuJoCo rendering; tried "
        + "; ".join(errors)
        + ". Install Mesa EGL (libegl1) or OSMesa (libosmesa6), or use obs_mode='lowdim'."
    )
