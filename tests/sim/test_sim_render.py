"""Offscreen rendering: run in a subprocess with MUJOCO_GL=egl; skipped where no GL exists."""

import os
import subprocess
import sys

import numpy as np
import pytest

pytestmark = pytest.mark.sim

SCRIPT = r"""
import sys
from revertive.sim import make
from revertive.sim.render import RenderingUnavailable, render_frame, save_png
try:
    env = make("drawer", seed=0)
    rgb = render_frame(env, width=160, height=120)
except RenderingUnavailable as exc:
    print("UNAVAILABLE", exc)
    sys.exit(0)
save_png(sys.argv[1], rgb)
print("OK", rgb.shape, rgb.dtype, rgb.std())
"""


def test_render_a_frame_to_png(tmp_path):
    out = tmp_path / "frame.png"
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    proc = subprocess.run([sys.executable, "-c", SCRIPT, str(out)], capture_output=True,
                          text=True, env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    if proc.stdout.startswith("UNAVAILABLE"):
        pytest.skip(proc.stdout.strip())
    assert proc.stdout.startswith("OK (120, 160, 3) uint8")
    from matplotlib import image

    img = image.imread(out)
    assert img.shape[:2] == (120, 160)
    assert np.std(img) > 0.02  # a picture, not a blank frame


NO_GL_SCRIPT = r"""
from types import SimpleNamespace
import mujoco
from revertive.sim.render import RenderingUnavailable, make_renderer
model = mujoco.MjModel.from_xml_string("<mujoco><worldbody/></mujoco>")
try:
    make_renderer(SimpleNamespace(model=model), 32, 32)
    print("OK")
except RenderingUnavailable as exc:
    print("UNAVAILABLE", exc)
"""


def test_without_gl_the_error_says_what_to_do():
    env = dict(os.environ, MUJOCO_GL="glfw", DISPLAY="")
    proc = subprocess.run([sys.executable, "-c", NO_GL_SCRIPT], capture_output=True,
                          text=True, env=env, timeout=120)
    if proc.stdout.startswith("OK"):
        pytest.skip("a display is available here")
    assert "UNAVAILABLE" in proc.stdout and "MUJOCO_GL=egl" in proc.stdout


VIDEO_SCRIPT = r"""
import sys
from revertive.sim import make
from revertive.sim.render import RenderingUnavailable, record_frames, write_mp4
try:
    env = make("pick_and_place", seed=1)
    frames = record_frames(env, lambda: env.demonstrate(until="pre_pick"), sys.argv[1], fps=10,
                           width=160, height=120)
except RenderingUnavailable as exc:
    print("UNAVAILABLE", exc)
    sys.exit(0)
path = write_mp4(frames, sys.argv[2], fps=10)
print("OK", len(frames))
"""


def test_a_trial_renders_to_png_frames_and_mp4(tmp_path):
    pytest.importorskip("imageio_ffmpeg")
    mp4 = tmp_path / "trial.mp4"
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    proc = subprocess.run([sys.executable, "-c", VIDEO_SCRIPT, str(tmp_path / "frames"), str(mp4)],
                          capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    if proc.stdout.startswith("UNAVAILABLE"):
        pytest.skip(proc.stdout.strip())
    n_frames = int(proc.stdout.split()[1])
    assert n_frames >= 10
    import imageio.v2 as imageio

    reader = imageio.get_reader(mp4)
    decoded = [f for f in reader]
    reader.close()
    assert len(decoded) == n_frames and decoded[0].shape[:2] == (120, 160)
    assert np.std(decoded[-1]) > 5  # a picture, not a blank frame
