"""Setup's self-test: choose the rendering backend, build the world and render one frame.

    python -m pipelines.selftest
"""

from __future__ import annotations

import sys


def main() -> int:
    try:
        from control.sim.gl import RenderingUnavailableError, check_rendering
    except ImportError as e:
        print(f"self-test: the project is not installed ({e}); run `make setup`", file=sys.stderr)
        return 1
    try:
        backend = check_rendering()
        from control.sim import PushWorld

        world = PushWorld()
        image = world.render_rgb()
        view = world.cube_view()
    except RenderingUnavailableError as e:
        print(f"self-test FAILED: {e}", file=sys.stderr)
        return 1
    if image.shape != (64, 64, 3) or image.std() < 1.0:
        print(f"self-test FAILED: the rendered frame is blank or malformed (shape {image.shape}, std {image.std():.2f}); "
              f"try another backend: MUJOCO_GL=osmesa make setup", file=sys.stderr)
        return 1
    print(f"self-test ok: MUJOCO_GL={backend}, rendered a {image.shape[0]}x{image.shape[1]} frame "
          f"(cube visible fraction {view.visible_fraction:.2f}, mean pixel {image.mean():.0f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
