"""``python -m mmjax.render``: videos of a trained policy, rolled out in MJX, drawn by MuJoCo.

    python -m mmjax.render runs/ft --robot gen-0-3 --out walk.mp4 [--task ft] [--steps 1000]
    python -m mmjax.render runs/vt --robots unimals/data/test --grid 9 --task vt --out grid.mp4
    python -m mmjax.render runs/ft/checkpoints/120 --robot gen-0-3 --snapshot frame.png --out walk.gif

The policy (`mmjax.policy.load_policy`, deterministic mean actions unless ``--stochastic``)
drives one env per robot shown, on device, for ``--steps`` control steps or until the episode
ends (`mmjax.eval.rollout_trajectory`, the same env and observation path as training). The
recorded states are then drawn on the host by MuJoCo's offscreen renderer: each robot's own
template model (`mmjax.template.template_mjcf`, the qpos layout of the simulation) with a
checker floor or the env's own terrain, ghost slots invisible, and a camera that follows the
torso with smoothing. ``--grid N`` tiles N robots (the named ones, then the folder's next ones);
a robot whose episode ended holds its last frame. One frame per control step, 50 fps = real
time (``--every K`` keeps every K-th).

mp4 needs ``imageio[ffmpeg]`` (``pip install 'mmjax[video]'``); ``.gif`` uses Pillow only.
Headless rendering needs an OpenGL backend without a display: ``MUJOCO_GL=egl`` (Mesa or the
GPU driver) or ``osmesa``; with MUJOCO_GL unset the command finds one that works and runs
itself under it (the backend is fixed when mujoco is first imported).
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco  # (imported by `mmjax` already: the GL backend is fixed before this module runs)
import numpy as np
from PIL import Image

from mmjax.errors import UserError, reports_user_errors
from mmjax.eval import make_eval_env, policy_and_robots, robots_named, rollout_trajectory
from mmjax.template import template_mjcf
from unimals.show import BACKENDS, probe_backend

TORSO_RGBA = "0.85 0.45 0.2 1"
LIMB_RGBA = "0.25 0.45 0.75 1"


class RenderError(UserError):
    """No OpenGL context, or no video writer; the message says what to install."""


# --------------------------------------------------------------------------------------------
# Scene
# --------------------------------------------------------------------------------------------


def render_mjcf(template, k: int, width: int = 640, height: int = 480) -> str:
    """Robot k's template MJCF (same bodies, joints and qpos layout as the simulated model)
    with things to look at: a checker floor (or a coloured terrain), a skybox, a light, robot
    colours, ghost geoms fully transparent (and moved to their bodies, out of the scene's
    extent), and an offscreen buffer of the frame size."""
    layout = template.layout
    slots = layout.tree.slot_of[k]
    root = ET.fromstring(template_mjcf(layout, template.robots[k], slots))
    visual = ET.SubElement(root, "visual")
    ET.SubElement(visual, "global", offwidth=str(max(width, 64)), offheight=str(max(height, 64)))
    ET.SubElement(visual, "headlight", ambient="0.3 0.3 0.3", diffuse="0.4 0.4 0.4", specular="0.1 0.1 0.1")
    ET.SubElement(visual, "quality", shadowsize="2048")
    asset = root.find("asset")
    if asset is None:
        asset = ET.Element("asset")
        root.insert(list(root).index(root.find("worldbody")), asset)
    ET.SubElement(asset, "texture", name="sky", type="skybox", builtin="gradient", rgb1="0.6 0.75 0.9",
                  rgb2="0.95 0.95 0.98", width="256", height="256")
    ET.SubElement(asset, "texture", name="grid", type="2d", builtin="checker", rgb1="0.82 0.82 0.8",
                  rgb2="0.68 0.68 0.66", width="512", height="512", mark="edge", markrgb="0.5 0.5 0.5")
    ET.SubElement(asset, "material", name="grid", texture="grid", texrepeat="1 1", texuniform="true",
                  reflectance="0")
    ET.SubElement(asset, "texture", name="earth", type="2d", builtin="checker", rgb1="0.62 0.52 0.38",
                  rgb2="0.55 0.46 0.33", width="512", height="512")
    ET.SubElement(asset, "material", name="terrain", texture="earth", texrepeat="110 40", reflectance="0")
    real = {f"g{s}" for s in slots}
    world = root.find("worldbody")
    ET.SubElement(world, "light", name="sun", directional="true", pos="0 0 20", dir="0.3 0.4 -1",
                  diffuse="0.6 0.6 0.6", castshadow="true")
    for geom in root.iter("geom"):
        name = geom.get("name", "")
        if name == "floor":
            if layout.terrain is None:
                geom.set("material", "grid")
        elif name == "terrain":
            geom.set("material", "terrain")
        elif name in real:
            geom.set("rgba", TORSO_RGBA if name == "g0" else LIMB_RGBA)
        else:  # a ghost slot's geom: invisible, and back at its body (not parked 100+ m up), so
            # that MuJoCo's scene scale (m.stat.extent, from which it derives the near clip plane
            # znear = 0.01 x extent, the far plane and the shadow range) is the robot's own and
            # not hundreds of metres: that put the near plane metres away, cutting the robot out
            geom.set("rgba", "0 0 0 0")
            geom.set("pos", "0 0 0")
    return ET.tostring(root, encoding="unicode")


def _renderer(model, width: int, height: int):
    try:
        return mujoco.Renderer(model, height=height, width=width)
    except Exception as e:  # no GL context could be made
        raise RenderError(
            f"cannot create an offscreen OpenGL context with MUJOCO_GL={os.environ.get('MUJOCO_GL', '(unset)')}: "
            f"{e}. Use MUJOCO_GL=egl (Mesa's or the GPU driver's EGL) or MUJOCO_GL=osmesa "
            "(apt-get install -y libosmesa6)."
        ) from None


def render_frames(template, k: int, qpos, terrain=None, *, width: int = 640, height: int = 480,
                  distance: float | None = None, azimuth: float = 120.0, elevation: float = -20.0,
                  smoothing: float = 0.1) -> np.ndarray:
    """(T, H, W, 3) uint8 frames of robot k at the template qpos vectors `qpos` (T, nq), on
    the env's terrain elevation data if given, from a camera that follows the torso: its
    look-at point moves `smoothing` of the way to the torso each frame, at a distance that
    frames the robot (default 2 x its extent, at least 1.5 m)."""
    qpos = np.asarray(qpos, np.float64).reshape(-1, template.mj_model.nq)
    m = mujoco.MjModel.from_xml_string(render_mjcf(template, k, width, height))
    # the near clip plane 5 cm from the camera: MuJoCo puts it at vis.map.znear x stat.extent,
    # which a terrain (stat.extent 100+ m, so 1+ m) would push into a small robot's limbs
    m.vis.map.znear = 0.05 / m.stat.extent
    if terrain is not None and m.nhfield:
        m.hfield_data[:] = np.asarray(terrain, np.float32).reshape(-1)
    d = mujoco.MjData(m)
    renderer = _renderer(m, width, height)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.azimuth, cam.elevation = azimuth, elevation
    real = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"g{s}") for s in template.layout.tree.slot_of[k]]
    frames = np.zeros((len(qpos), height, width, 3), np.uint8)
    lookat = None
    try:
        for t, q in enumerate(qpos):
            d.qpos[:] = q
            mujoco.mj_kinematics(m, d)
            torso = d.xpos[1].copy()
            if lookat is None:
                lookat = torso
                if distance is None:
                    pts = d.geom_xpos[real]
                    extent = float(np.linalg.norm(pts.max(0) - pts.min(0))) + 0.3
                    distance = max(1.5, 2.0 * extent)
            else:
                lookat = lookat + smoothing * (torso - lookat)
            cam.lookat[:] = lookat
            cam.distance = distance
            renderer.update_scene(d, camera=cam)
            frames[t] = renderer.render()
    finally:
        renderer.close()
    return frames


def tile(videos: list[np.ndarray], columns: int | None = None) -> np.ndarray:
    """Videos (T_i, H, W, 3) of one frame size as one grid video; shorter ones hold their last
    frame, empty cells are black."""
    n = len(videos)
    columns = columns or math.ceil(math.sqrt(n))
    rows = math.ceil(n / columns)
    T = max(len(v) for v in videos)
    _, H, W, C = videos[0].shape
    out = np.zeros((T, rows * H, columns * W, C), np.uint8)
    for i, v in enumerate(videos):
        r, c = divmod(i, columns)
        held = np.concatenate([v, np.repeat(v[-1:], T - len(v), 0)]) if len(v) < T else v
        out[:, r * H:(r + 1) * H, c * W:(c + 1) * W] = held
    return out


def write_video(frames: np.ndarray, path: str | Path, fps: float = 50.0) -> Path:
    """mp4 (or anything ffmpeg writes) via imageio[ffmpeg]; .gif via Pillow."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".gif":
        images = [Image.fromarray(f) for f in frames]
        images[0].save(path, save_all=True, append_images=images[1:], duration=max(1, round(1000 / fps)), loop=0)
        return path
    try:  # optional (the video extra)
        import imageio.v2 as imageio
    except ImportError:
        raise RenderError(f"writing {path.suffix or 'video'} files needs imageio with ffmpeg: "
                          "pip install 'mmjax[video]' (or write a .gif)") from None
    try:
        writer = imageio.get_writer(path, fps=fps, codec="libx264", quality=7, macro_block_size=2,
                                    pixelformat="yuv420p")
    except Exception as e:  # e.g. imageio without its ffmpeg plugin
        raise RenderError(f"cannot open a video writer for {path}: {e}. pip install 'mmjax[video]'") from None
    with writer:
        for f in frames:
            writer.append_data(f)
    return path


def save_png(frame: np.ndarray, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(frame).save(path)
    return path


# --------------------------------------------------------------------------------------------
# Policy videos
# --------------------------------------------------------------------------------------------


def policy_videos(policy, robots, task: str | None, steps: int, *, seed: int = 0, deterministic: bool = True,
                  width: int = 640, height: int = 480, every: int = 1, episode_length: int | None = None):
    """Roll out `policy` on each robot (one env each, one jitted scan) and render every robot's
    episode. Returns (videos, trajectory, env); a video ends with its episode."""
    env = make_eval_env(policy, robots, task, num_envs=len(robots), episode_length=episode_length)
    traj = rollout_trajectory(policy, env, np.arange(len(robots)), steps, seed=seed, deterministic=deterministic)
    videos = []
    for i in range(len(robots)):
        alive = np.nonzero(traj["alive"][:, i])[0]
        q = traj["qpos"][: alive[-1] + 1 : every, i]
        terrain = traj["terrain"][i] if env.spec is not None else None
        videos.append(render_frames(env.template, i, q, terrain, width=width, height=height))
    return videos, traj, env


def _even(x: int) -> int:
    return max(16, x - x % 2)


@reports_user_errors
def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    p = argparse.ArgumentParser(prog="python -m mmjax.render", description=__doc__.split("\n\n")[0])
    p.add_argument("run", help="training run folder, or one checkpoint RUN/checkpoints/STEP")
    p.add_argument("--robot", action="append", default=[], help="robot name (repeatable); default: the folder's first")
    p.add_argument("--robots", default=None, help="robot folder; default: the run's training robots")
    p.add_argument("--task", default=None, help="default: the run's task")
    p.add_argument("--out", default="video.mp4", help=".mp4 (imageio[ffmpeg]) or .gif")
    p.add_argument("--steps", type=int, default=1000, help="control steps at most (the episode may end first)")
    p.add_argument("--grid", type=int, default=0, help="tile this many robots in one video")
    p.add_argument("--step", type=int, default=None, help="checkpoint; default: the latest")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--stochastic", action="store_true", help="sample actions instead of the mean")
    p.add_argument("--width", type=int, default=None, help="of one robot's picture (default 640, 320 in a grid)")
    p.add_argument("--height", type=int, default=None, help="(default 480, 240 in a grid)")
    p.add_argument("--fps", type=float, default=50.0, help="50 = real time at one frame per control step")
    p.add_argument("--every", type=int, default=1, help="keep every K-th frame")
    p.add_argument("--snapshot", default=None, help="also write the middle frame to this PNG")
    args = p.parse_args(argv)
    if args.steps < 1 or args.every < 1 or args.grid < 0:
        p.error("--steps and --every must be >= 1, --grid >= 0")

    if "MUJOCO_GL" not in os.environ:  # the backend is chosen at mujoco's import: run anew
        backend = probe_backend(BACKENDS)
        if backend is None:
            print(f"error: no headless OpenGL backend works here (tried MUJOCO_GL={', '.join(BACKENDS)}); "
                  "install Mesa's EGL (libegl1) or OSMesa (libosmesa6)", file=sys.stderr)
            return 2
        env = dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)
        with warnings.catch_warnings():  # JAX is imported, but the child execs at once
            warnings.simplefilter("ignore", RuntimeWarning)
            return subprocess.run([sys.executable, "-m", "mmjax.render", *argv], env=env).returncode

    policy, robots_dir, folder = policy_and_robots(args.run, args.step, args.robots, limit=None)
    chosen = robots_named(folder, args.robot, robots_dir) or folder[:1]
    if args.grid:
        rest = [r for r in folder if r not in chosen]
        chosen = (chosen + rest)[: args.grid]
    width = _even(args.width or (320 if args.grid else 640))
    height = _even(args.height or (240 if args.grid else 480))
    videos, traj, env = policy_videos(policy, chosen, args.task, args.steps, seed=args.seed,
                                      deterministic=not args.stochastic, width=width, height=height,
                                      every=args.every)
    frames = tile(videos) if args.grid else videos[0]
    path = write_video(frames, args.out, fps=args.fps / args.every)
    if args.snapshot:
        save_png(frames[len(frames) // 2], args.snapshot)
    returns = (traj["reward"] * traj["alive"][:-1]).sum(0)
    lengths = traj["alive"][:-1].sum(0)
    for r, ret, n in zip(chosen, returns, lengths):
        print(f"{r.name}: return {ret:.2f} over {n} steps")
    print(f"wrote {path} ({len(frames)} frames, {frames.shape[2]}x{frames.shape[1]}, "
          f"MUJOCO_GL={os.environ['MUJOCO_GL']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
