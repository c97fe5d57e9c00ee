"""Choose a headless OpenGL backend for MuJoCo before ``mujoco`` is imported.

MuJoCo reads ``MUJOCO_GL`` once, when its rendering module is first imported, and a
process cannot switch backend afterwards. So the choice is made here, by probing each
candidate in a short subprocess, and the winner is written to ``os.environ`` so that
every child process (dataset workers, vector envs) inherits it without probing again.

A user who sets ``MUJOCO_GL`` themselves is obeyed; a value that does not work is
reported with the packages to install.
"""

from __future__ import annotations

import os
import subprocess
import sys

#: Tried in this order when MUJOCO_GL is unset. EGL first: on this machine's Mesa it is
#: the faster software path; OSMesa is the fallback that needs only libosmesa6.
CANDIDATES = ("egl", "osmesa")

#: Debian packages each backend needs (what ``make setup`` installs).
DEBIAN_PACKAGES = {
    "egl": "libegl1 libegl-mesa0 libopengl0 libgl1-mesa-dri",
    "osmesa": "libosmesa6",
}

_PROBE = (
    "import mujoco\n"
    "m = mujoco.MjModel.from_xml_string('<mujoco><worldbody><geom size=\"1\"/></worldbody></mujoco>')\n"
    "r = mujoco.Renderer(m, 8, 8)\n"
    "d = mujoco.MjData(m)\n"
    "r.update_scene(d)\n"
    "assert r.render().shape == (8, 8, 3)\n"
)


class RenderingUnavailableError(RuntimeError):
    """No headless OpenGL backend can render on this machine."""


def probe(backend: str, timeout_s: float = 60.0) -> tuple[bool, str]:
    """Render one 8x8 frame with ``backend`` in a subprocess; return (ok, stderr tail)."""
    env = dict(os.environ, MUJOCO_GL=backend)
    if backend == "osmesa":
        env.setdefault("PYOPENGL_PLATFORM", "osmesa")
    elif backend == "egl":
        env.setdefault("PYOPENGL_PLATFORM", "egl")
    try:
        proc = subprocess.run(
            [sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, timeout=timeout_s
        )
    except subprocess.TimeoutExpired:
        return False, f"probe timed out after {timeout_s:.0f} s"
    return proc.returncode == 0, proc.stderr.strip()[-400:]


def _install_hint() -> str:
    pkgs = " ".join(DEBIAN_PACKAGES.values())
    return (
        f"Install the Debian packages for headless rendering (`make setup` does this as root): "
        f"apt-get install -y {pkgs}; or set MUJOCO_GL to a backend that works here ({', '.join(DEBIAN_PACKAGES)})."
    )


def select_backend() -> str:
    """Return the MUJOCO_GL backend to use, setting it in ``os.environ`` if it was unset.

    Must run before the first ``import mujoco`` in the process (``control.sim`` does it).
    """
    chosen = os.environ.get("MUJOCO_GL", "").strip().lower()
    if chosen:
        if chosen in DEBIAN_PACKAGES:
            os.environ.setdefault("PYOPENGL_PLATFORM", chosen)
        return chosen
    if "mujoco" in sys.modules:
        # Too late to choose: mujoco already fixed its backend (its default, GLFW, which
        # needs a display). Say so instead of failing later with an obscure GL error.
        raise RenderingUnavailableError(
            "mujoco was imported before control.sim could choose a headless backend; import control.sim "
            "first or set MUJOCO_GL=egl (or osmesa) in the environment."
        )
    errors = []
    for backend in CANDIDATES:
        ok, err = probe(backend)
        if ok:
            os.environ["MUJOCO_GL"] = backend
            os.environ.setdefault("PYOPENGL_PLATFORM", backend)
            return backend
        errors.append(f"  {backend}: {err.splitlines()[-1] if err else 'failed'}")
    raise RenderingUnavailableError(
        "No headless OpenGL backend works:\n" + "\n".join(errors) + "\n" + _install_hint()
    )


def check_rendering() -> str:
    """Fail with the install hint unless the configured backend renders a frame; return it."""
    backend = select_backend()
    ok, err = probe(backend)
    if not ok:
        raise RenderingUnavailableError(f"MUJOCO_GL={backend} cannot render: {err}\n{_install_hint()}")
    return backend
