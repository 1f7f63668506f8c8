"""Headless OpenGL backend choice for MuJoCo: EGL by default, OSMesa as a fallback.

MuJoCo picks its GL backend from ``MUJOCO_GL`` when ``mujoco`` is first imported, so
:func:`set_default_backend` runs before robosuite is imported (``make_env`` does this), and
:func:`ensure_headless_gl` probes the backend once before the first renderer is built. When
EGL cannot open a context and the user did not choose a backend, the renderer's context class
is switched to OSMesa (``mujoco.osmesa``, needs ``libosmesa6``).
"""

from __future__ import annotations

import os

from fgo_studio.errors import ConfigError

DEFAULT_BACKEND = "egl"
_USER_CHOICE = "MUJOCO_GL" in os.environ
_CHECKED: str | None = None


def set_default_backend() -> str:
    """Set ``MUJOCO_GL`` and ``PYOPENGL_PLATFORM`` to EGL unless the user chose; returns the backend."""
    backend = os.environ.setdefault("MUJOCO_GL", DEFAULT_BACKEND)
    os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    return backend


def _probe(ctx_cls) -> None:
    ctx = ctx_cls(8, 8)
    ctx.make_current()
    ctx.free()


def ensure_headless_gl() -> str:
    """Check that an off-screen GL context opens; fall back to OSMesa if EGL fails.

    Returns the backend in use; raises ``ConfigError`` (with what to install) when none works.
    """
    global _CHECKED
    if _CHECKED is not None:
        return _CHECKED
    backend = set_default_backend()
    from mujoco.rendering.classic import gl_context

    errors = []
    try:
        if gl_context.GLContext is None:
            raise RuntimeError(f"MUJOCO_GL={backend!r} gives no off-screen context")
        _probe(gl_context.GLContext)
        _CHECKED = backend
        return backend
    except Exception as e:  # noqa: BLE001 - report every backend's failure
        errors.append(f"{backend}: {e}")
    if not _USER_CHOICE and backend != "osmesa":
        try:
            from mujoco.osmesa import GLContext as OSMesaContext

            _probe(OSMesaContext)
            gl_context.GLContext = OSMesaContext  # mujoco.Renderer reads this attribute when it opens a context
            os.environ["MUJOCO_GL"] = "osmesa"
            _CHECKED = "osmesa"
            return _CHECKED
        except Exception as e:  # noqa: BLE001
            errors.append(f"osmesa: {e}")
    raise ConfigError(
        "no headless OpenGL backend works for MuJoCo rendering; tried "
        + "; ".join(errors)
        + ". Install Mesa EGL (libegl1) or OSMesa (libosmesa6), or use obs_mode='lowdim'."
    )
