"""Render a UNIMAL robot to a PNG with MuJoCo's offscreen renderer (headless).

    MUJOCO_GL=egl python -m unimals.show ROBOT.xml --out robot.png

Headless rendering needs an OpenGL backend without a display: ``MUJOCO_GL=egl`` (Mesa's EGL,
software llvmpipe on a CPU machine, or the GPU driver's EGL) or ``MUJOCO_GL=osmesa`` (Debian:
``apt-get install -y libosmesa6``). If ``MUJOCO_GL`` is unset this command tries ``egl`` first,
then ``osmesa``. A floor plane, a light and a camera looking at the robot from the side are added
for the picture only (the robot file is not changed). ``--settle S`` simulates S seconds with
zero control on the floor first (``filterparent`` enabled), to see the standing pose.

In your own process (a notebook), call ``headless_gl()`` before anything imports mujoco: it sets
``MUJOCO_GL`` to the first backend that works here (``probe_backend``), or returns None.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np


BACKENDS = ("egl", "osmesa")


class RenderError(RuntimeError):
    pass


def probe_backend(backends: tuple[str, ...] = BACKENDS) -> str | None:
    """The first of `backends` with which MuJoCo can make an offscreen OpenGL context, tried in a
    fresh process each (a backend is fixed when mujoco is first imported); None if none works."""
    code = "import mujoco; c = mujoco.GLContext(16, 16); c.make_current(); c.free()"
    for backend in backends:
        env = dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)
        with warnings.catch_warnings():  # fork while JAX threads run: harmless, the child execs
            warnings.simplefilter("ignore", RuntimeWarning)
            try:
                p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                                   timeout=120)
            except subprocess.TimeoutExpired:
                continue
        if p.returncode == 0:
            return backend
    return None


def headless_gl() -> str | None:
    """For notebooks and scripts that render in their own process: make MuJoCo's offscreen
    rendering work without a display. If ``MUJOCO_GL`` is unset and mujoco is not imported yet,
    set it (and ``PYOPENGL_PLATFORM``) to the first backend of `BACKENDS` that works here.
    Returns the backend in use, or None when rendering cannot work (no backend works, or mujoco
    was imported before with none chosen: restart the kernel and call this first)."""
    if os.environ.get("MUJOCO_GL"):
        return os.environ["MUJOCO_GL"]
    if "mujoco" in sys.modules:
        return None
    backend = probe_backend()
    if backend is not None:
        os.environ["MUJOCO_GL"] = backend
        os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    return backend


def _scene_xml(text: str) -> str:
    root = ET.fromstring(text)
    wb = root.find("worldbody")
    floor = ET.Element("geom", name="show_floor", type="plane", size="20 20 0.1",
                       rgba=".85 .85 .85 1", pos="0 0 0")
    wb.insert(0, floor)
    wb.insert(0, ET.Element("light", name="show_light", pos="1 -2 4", dir="-0.2 0.4 -1",
                            directional="true", diffuse=".6 .6 .6", castshadow="true"))
    opt = root.find("option")
    if opt is not None and opt.find("flag") is not None:
        opt.find("flag").set("filterparent", "enable")
    # the template's 'grid' material may be missing in foreign files: give the floor a colour only
    vis = root.find("visual")
    if vis is None:
        vis = ET.SubElement(root, "visual")
    glob = vis.find("global")
    if glob is None:
        glob = ET.SubElement(vis, "global")
    glob.set("offwidth", "1920")
    glob.set("offheight", "1440")
    return ET.tostring(root, encoding="unicode")


def render(xml_path: str | os.PathLike, out: str | os.PathLike, *, width: int = 800,
           height: int = 600, settle: float = 0.0, azimuth: float = 120.0,
           elevation: float = -20.0) -> Path:
    import mujoco  # here, not at the top: headless_gl() must choose the GL backend before mujoco loads

    text = Path(xml_path).read_text()
    model = mujoco.MjModel.from_xml_string(_scene_xml(text))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    for _ in range(int(round(settle / model.opt.timestep))):
        mujoco.mj_step(model, data)
    try:
        renderer = mujoco.Renderer(model, height=height, width=width)
    except Exception as e:  # no GL context could be made
        raise RenderError(
            f"cannot create an offscreen OpenGL context with MUJOCO_GL="
            f"{os.environ.get('MUJOCO_GL', '(unset)')}: {e}. Install Mesa's EGL "
            "(libegl1) or OSMesa (apt-get install -y libosmesa6) and set MUJOCO_GL=egl or osmesa."
        ) from None
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] != 0]
    pts = data.geom_xpos[geoms]
    lo, hi = pts.min(0) - 0.1, pts.max(0) + 0.1
    lo[2] = 0.0
    cam.lookat[:] = (lo + hi) / 2
    cam.distance = max(1.2, 1.8 * float(np.linalg.norm(hi - lo)))
    cam.azimuth, cam.elevation = azimuth, elevation
    renderer.update_scene(data, camera=cam)
    pixels = renderer.render()
    renderer.close()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    import matplotlib  # slow to import; Agg before pyplot

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.imsave(out, pixels)
    return out


def _child_render(args: argparse.Namespace, backend: str) -> tuple[int, str]:
    """Runs the render in a fresh process with ``MUJOCO_GL=backend`` (a backend is chosen when
    mujoco is first imported, so trying another one needs a new process)."""
    env = dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)
    cmd = [sys.executable, "-m", "unimals.show", str(args.robot), "--out", str(args.out),
           "--width", str(args.width), "--height", str(args.height), "--settle", str(args.settle),
           "--azimuth", str(args.azimuth), "--elevation", str(args.elevation)]
    p = subprocess.run(cmd, env=env, capture_output=True, text=True)
    return p.returncode, (p.stderr or p.stdout).strip()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m unimals.show", description=__doc__.split("\n")[0])
    ap.add_argument("robot", help="robot MJCF file")
    ap.add_argument("--out", default="robot.png")
    ap.add_argument("--width", type=int, default=800)
    ap.add_argument("--height", type=int, default=600)
    ap.add_argument("--settle", type=float, default=0.0, help="seconds of zero-control simulation")
    ap.add_argument("--azimuth", type=float, default=120.0)
    ap.add_argument("--elevation", type=float, default=-20.0)
    args = ap.parse_args(argv)
    if not Path(args.robot).is_file():
        ap.error(f"no such file: {args.robot}")

    if "MUJOCO_GL" not in os.environ:  # try the headless backends in turn
        errors = []
        for backend in BACKENDS:
            rc, msg = _child_render(args, backend)
            if rc == 0:
                print(msg or f"wrote {args.out} (MUJOCO_GL={backend})")
                return 0
            errors.append(f"MUJOCO_GL={backend}: {msg.splitlines()[-1] if msg else rc}")
        print("error: headless rendering is impossible here:\n  " + "\n  ".join(errors),
              file=sys.stderr)
        return 2
    try:
        path = render(args.robot, args.out, width=args.width, height=args.height,
                      settle=args.settle, azimuth=args.azimuth, elevation=args.elevation)
    except RenderError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except Exception as e:  # GL backend import failures surface here
        print(f"error: rendering failed with MUJOCO_GL={os.environ['MUJOCO_GL']}: "
              f"{type(e).__name__}: {e}", file=sys.stderr)
        return 2
    print(f"wrote {path} (MUJOCO_GL={os.environ['MUJOCO_GL']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
