"""Offscreen pictures of a simulated trial (PNG frames), where an OpenGL context exists.

MuJoCo picks its OpenGL backend when it is first imported, from the ``MUJOCO_GL`` environment
variable: headless machines need ``MUJOCO_GL=egl`` (GPU or Mesa EGL) or ``MUJOCO_GL=osmesa``
(software) set *before* Python starts. Without a usable context every function here raises
`RenderingUnavailable` saying so.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import mujoco
import numpy as np

from revertive.exceptions import RevertiveError

#: The default view: the workspace seen from behind the robot, on its right, from above.
DEFAULT_VIEW = {"lookat": (0.5, 0.0, 0.15), "distance": 1.7, "azimuth": -140.0, "elevation": -30.0}


class RenderingUnavailable(RevertiveError, RuntimeError):
    """No OpenGL context can be created in this process."""


def _camera(view: dict | None) -> mujoco.MjvCamera:
    v = dict(DEFAULT_VIEW, **(view or {}))
    cam = mujoco.MjvCamera()
    cam.lookat[:] = v["lookat"]
    cam.distance, cam.azimuth, cam.elevation = v["distance"], v["azimuth"], v["elevation"]
    return cam


def make_renderer(env, width: int = 640, height: int = 480) -> mujoco.Renderer:
    """A `mujoco.Renderer` for the environment's model, or `RenderingUnavailable`."""
    try:
        return mujoco.Renderer(env.model, height=height, width=width)
    except Exception as exc:  # MuJoCo raises various errors when no GL platform loads
        backend = os.environ.get("MUJOCO_GL", "<unset>")
        raise RenderingUnavailable(
            f"offscreen rendering is unavailable (MUJOCO_GL={backend}): {exc}. On a headless "
            f"machine start Python with MUJOCO_GL=egl or MUJOCO_GL=osmesa"
        ) from None


def render_frame(env, renderer: mujoco.Renderer | None = None, view: dict | None = None,
                 width: int = 640, height: int = 480) -> np.ndarray:
    """The current scene as an RGB image, shape (height, width, 3), dtype uint8."""
    renderer = renderer or make_renderer(env, width, height)
    renderer.update_scene(env.data, camera=_camera(view))
    return renderer.render().copy()


def save_png(path: str | Path, rgb: np.ndarray) -> Path:
    """Write an RGB image (H, W, 3) uint8 to a PNG file."""
    from matplotlib import image

    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"expected an (H, W, 3) uint8 image, got shape {rgb.shape} {rgb.dtype}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    image.imsave(path, rgb)
    return path


def record_frames(env, run: Callable[[], object], out_dir: str | Path, fps: float = 10.0,
                  view: dict | None = None, width: int = 640, height: int = 480) -> list[Path]:
    """Run `run()` (e.g. ``lambda: env.demonstrate()``) and save PNG frames at `fps` Hz.

    Returns the frame paths, ``frame_00000.png`` onwards, in `out_dir`.
    """
    renderer = make_renderer(env, width, height)
    out_dir = Path(out_dir)
    every = max(1, int(round(env.rate_hz / fps)))
    paths: list[Path] = []
    count = [0]

    def grab(_obs) -> None:
        count[0] += 1
        if count[0] % every == 0:
            rgb = render_frame(env, renderer, view)
            paths.append(save_png(out_dir / f"frame_{len(paths):05d}.png", rgb))

    env.add_sample_callback(grab)
    try:
        run()
    finally:
        env.remove_sample_callback(grab)
        renderer.close()
    return paths


def write_mp4(frames: list[Path] | list[np.ndarray], path: str | Path, fps: float = 10.0) -> Path:
    """Encode PNG frames (paths) or (H, W, 3) uint8 images into an H.264 MP4 at `fps`.

    Needs the `imageio-ffmpeg` package (in the `video` and `dev` extras), which ships ffmpeg.
    """
    try:
        import imageio.v2 as imageio
        import imageio_ffmpeg  # noqa: F401  (the ffmpeg binary imageio's writer uses)
    except ImportError:
        raise RenderingUnavailable(
            "writing MP4 needs imageio-ffmpeg: pip install 'revertive[video]' (PNG frames need nothing)"
        ) from None
    if len(frames) == 0:
        raise ValueError("no frames to encode")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with imageio.get_writer(path, fps=fps, codec="libx264", macro_block_size=8) as writer:
        for f in frames:
            rgb = imageio.imread(f)[..., :3] if isinstance(f, (str, Path)) else np.asarray(f)
            writer.append_data(np.ascontiguousarray(rgb, dtype=np.uint8))
    return path


def render_previews(out_dir: str | Path, seed: int = 0, width: int = 640,
                    height: int = 480) -> list[Path]:
    """One PNG per task, mid-task (object lifted / drawer pulled open), for the README."""
    from revertive.sim.env import make

    moments = {"pick_and_place": "pre_place", "drawer": "pull_to_open"}
    paths = []
    for task, until in moments.items():
        env = make(task, seed=seed)
        env.demonstrate(until=until)
        rgb = render_frame(env, width=width, height=height)
        paths.append(save_png(Path(out_dir) / f"sim_{task}.png", rgb))
    return paths
