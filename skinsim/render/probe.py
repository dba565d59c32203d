"""Whether off-screen rendering works here, asked once in a subprocess (a machine without GL
libraries segfaults at the first render instead of raising): :func:`probe_rendering`."""

from __future__ import annotations

import os
import subprocess
import sys

#: What to install when off-screen rendering does not work.
INSTALL_HINT = (
    "install EGL and Mesa's OpenGL drivers (Debian/Ubuntu: "
    "apt-get install libegl1 libgl1-mesa-dri) and set "
    "VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow"
)

_EGL = "vtkEGLRenderWindow"
_PROBE: tuple[bool, str] | None = None
_PROBE_ENV: dict[str, str | None] = {}

_PROBE_SCRIPT = r"""
import numpy as np, pyvista as pv
pl = pv.Plotter(off_screen=True, window_size=(64, 48))
pl.add_mesh(pv.Sphere(), color="orange")
img = pl.screenshot(return_img=True)
window = pl.ren_win.GetClassName()
pl.close()
assert img.shape[:2] == (48, 64), img.shape
assert float(np.std(img)) > 1.0, "blank image"
print("OK", window)
"""


class RenderError(RuntimeError):
    """Off-screen rendering is unavailable here (the message says what to install)."""


# --------------------------------------------------------------------------------------------
# probing


def _run_probe(env_value: str | None, timeout: float) -> tuple[bool, str]:
    env = dict(os.environ)
    if env_value is None:
        env.pop("VTK_DEFAULT_OPENGL_WINDOW", None)
    else:
        env["VTK_DEFAULT_OPENGL_WINDOW"] = env_value
    try:
        done = subprocess.run(
            [sys.executable, "-c", _PROBE_SCRIPT], env=env, capture_output=True, text=True, timeout=timeout
        )
    except subprocess.TimeoutExpired:
        return False, f"a test render did not finish in {timeout:g} s"
    if done.returncode == 0 and "OK" in done.stdout:
        window = done.stdout.split("OK", 1)[1].strip()
        return True, f"off-screen rendering works ({window})"
    if done.returncode < 0:
        reason = f"a test render died of signal {-done.returncode} (no usable OpenGL library?)"
    else:
        reason = f"a test render failed (exit {done.returncode})"
    tail = [line for line in (done.stderr or "").strip().splitlines() if line.strip()][-3:]
    return False, reason + (": " + " | ".join(tail) if tail else "")


def probe_rendering(timeout: float = 60.0) -> tuple[bool, str]:
    """Can this process render off-screen? ``(ok, message)``, cached per process.

    Runs a tiny PyVista render in a subprocess with ``VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow``
    (unless the variable is already set; if EGL fails, once more with VTK's own choice). On success
    this process's environment is set to the window that worked, so later renders use it. On failure
    the message says why and what to install (Debian: ``libegl1 libgl1-mesa-dri``).
    """
    global _PROBE
    if _PROBE is not None:
        return _PROBE
    user_value = os.environ.get("VTK_DEFAULT_OPENGL_WINDOW")
    attempts = [user_value] if user_value else [_EGL, None]
    reasons = []
    for value in attempts:
        ok, message = _run_probe(value, timeout)
        if ok:
            if value is not None:
                os.environ["VTK_DEFAULT_OPENGL_WINDOW"] = value
            _PROBE = (True, message)
            return _PROBE
        label = f"VTK_DEFAULT_OPENGL_WINDOW={value}" if value else "VTK's default window"
        reasons.append(f"{label}: {message}")
    _PROBE = (False, "off-screen rendering is unavailable (" + "; ".join(reasons) + "); " + INSTALL_HINT)
    return _PROBE


def _require_rendering() -> None:
    ok, message = probe_rendering()
    if not ok:
        raise RenderError(message)
