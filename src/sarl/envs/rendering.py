"""Headless OpenGL backend selection for MuJoCo rendering.

dm_control reads ``MUJOCO_GL`` once, when ``dm_control.mujoco`` is first imported, and PyOpenGL
fixes its platform (``PYOPENGL_PLATFORM``) on its first import. So the backend must be chosen
*before* anything imports dm_control, and a failed attempt cannot be retried in the same process.
:func:`ensure_gl_backend` therefore probes each candidate in a short-lived subprocess that really
creates a small GL context and a MuJoCo render context, and only then sets the variables here.

Order: a user-set ``MUJOCO_GL`` is honoured as is; otherwise EGL (fast, no X server), then OSMesa
(software, always headless). On this project's reference machines both run Mesa's llvmpipe at the
same speed.
"""

from __future__ import annotations

import os
import subprocess
import sys
import warnings

from sarl.errors import SetupError

#: Backends probed, in order, when ``MUJOCO_GL`` is not set by the user.
CANDIDATES: tuple[str, ...] = ("egl", "osmesa")

#: Values of ``MUJOCO_GL`` dm_control understands (``glfw`` needs a display).
VALID_BACKENDS: tuple[str, ...] = ("egl", "osmesa", "glfw")

#: Debian packages each headless backend needs.
DEBIAN_PACKAGES: dict[str, str] = {
    "egl": "libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0",
    "osmesa": "libosmesa6",
}

_PROBE_CODE = """
import sys
backend = sys.argv[1]
import mujoco
if backend == "egl":
    from mujoco.egl import GLContext
else:
    from mujoco.osmesa import GLContext
ctx = GLContext(32, 32)
ctx.make_current()
model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='0.1'/></worldbody></mujoco>")
con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
con.free()
ctx.free()
print("ok")
"""

_selected: str | None = None


def probe_backend(backend: str, timeout: float = 120.0) -> tuple[bool, str]:
    """Try to create a GL context with ``backend`` in a subprocess.

    Returns:
        ``(ok, detail)``: whether a context and a MuJoCo render context could be made, and the
        probe's error output when not.
    """
    env = dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)
    try:
        proc = subprocess.run(
            [sys.executable, "-c", _PROBE_CODE, backend],
            env=env,
            capture_output=True,
            text=True,
            timeout=timeout,
        )
    except (OSError, subprocess.TimeoutExpired) as exc:
        return False, f"{type(exc).__name__}: {exc}"
    ok = proc.returncode == 0 and proc.stdout.strip().endswith("ok")
    detail = (proc.stderr.strip().splitlines() or ["(no error output)"])[-1]
    return ok, "" if ok else detail


def ensure_gl_backend() -> str:
    """Choose the MuJoCo GL backend and export it; call before importing dm_control.

    Idempotent (the probe runs once per process). Honours a user-set ``MUJOCO_GL``.

    Returns:
        The backend name (``egl``, ``osmesa`` or the user's value).

    Raises:
        ValueError: ``MUJOCO_GL`` is set to something dm_control does not know.
        SetupError: no headless backend works; the message names the Debian packages to install.
    """
    global _selected
    if _selected is not None:
        return _selected
    user = os.environ.get("MUJOCO_GL")
    if user:
        if user.lower() not in VALID_BACKENDS:
            raise ValueError(f"MUJOCO_GL={user!r} is not a rendering backend; valid: {list(VALID_BACKENDS)}")
        if user.lower() in CANDIDATES:
            # PyOpenGL must agree with dm_control, or EGL/OSMesa contexts fail in odd ways.
            os.environ.setdefault("PYOPENGL_PLATFORM", user.lower())
        _selected = user.lower()
        return _selected
    if "dm_control._render" in sys.modules:
        # Someone imported dm_control first; its choice is final for this process.
        from dm_control import _render

        backend = str(getattr(_render, "BACKEND", None))
        warnings.warn(
            f"dm_control was imported before sarl chose a GL backend; it uses {backend!r}. "
            "Import sarl.envs first or set MUJOCO_GL=egl/osmesa.",
            stacklevel=2,
        )
        _selected = backend
        return _selected
    failures = []
    for backend in CANDIDATES:
        ok, detail = probe_backend(backend)
        if ok:
            os.environ["MUJOCO_GL"] = backend
            os.environ["PYOPENGL_PLATFORM"] = backend
            _selected = backend
            return backend
        failures.append(f"{backend}: {detail}")
    raise SetupError(
        "No headless OpenGL backend works for MuJoCo rendering (tried "
        + "; ".join(failures)
        + "). On Debian/Ubuntu install EGL with `apt-get install "
        + DEBIAN_PACKAGES["egl"]
        + "` or OSMesa with `apt-get install "
        + DEBIAN_PACKAGES["osmesa"]
        + "` (bash scripts/setup.sh does both), or set MUJOCO_GL to a backend that works."
    )
