"""MuJoCo's GL backend is chosen so that `import mujoco` cannot fail for want of libEGL."""

import ctypes
import json
import os
import subprocess
import sys

import pytest

from core import headless_gl
from train import residual_report


def _no_egl(name):
  raise OSError(f"{name}: cannot open shared object file")


def test_without_libegl_rendering_is_disabled(monkeypatch):
  monkeypatch.delenv("MUJOCO_GL", raising=False)
  monkeypatch.setattr(ctypes, "CDLL", _no_egl)
  assert not headless_gl.egl_available()
  assert headless_gl.choose_mujoco_gl() == "disable"
  assert headless_gl.rendering_disabled()


def test_with_libegl_egl_is_chosen(monkeypatch):
  monkeypatch.delenv("MUJOCO_GL", raising=False)
  monkeypatch.setattr(ctypes, "CDLL", lambda name: object())
  assert headless_gl.choose_mujoco_gl() == "egl"
  assert not headless_gl.rendering_disabled()


@pytest.mark.parametrize("chosen", ["osmesa", "glfw", "egl"])
def test_a_users_choice_is_kept(monkeypatch, chosen):
  monkeypatch.setenv("MUJOCO_GL", chosen)
  monkeypatch.setattr(ctypes, "CDLL", _no_egl)
  assert headless_gl.choose_mujoco_gl() == chosen


_RENDER_SCRIPT = """
import json, sys
import numpy as np
from PIL import Image
from core import headless_gl
assert headless_gl.choose_mujoco_gl() == "egl"
from ml_collections import config_dict
from mjx_tactile import envs
from train import residual_report
model = envs.make("PegInsertion").mj_model
episodes, steps = 2, 6
qpos = np.tile(model.qpos0, (episodes, steps, 1)).astype(np.float32)
qpos[:, :, 2] += np.linspace(0.0, 0.03, steps)             # hand_z: the hand rises 3 cm
qpos[1, :, 0] += 0.02                                      # hand_x: episode 2 is shifted
mocap_pos = np.tile(model.body_pos[model.body_mocapid >= 0], (episodes, 1, 1))
mocap_quat = np.tile(model.body_quat[model.body_mocapid >= 0], (episodes, 1, 1))
cfg = config_dict.create(video=config_dict.create(width=80, height=60, every=2),
                         env=config_dict.create(ctrl_dt=0.1))
video = {"variant": "residual_hybrid", "condition": "peg 20 mm", "overrides": {},
         "traj": (qpos, mocap_pos, mocap_quat)}
message = residual_report.render_video(video, sys.argv[1], cfg)
if message.startswith("no video"):
  print(json.dumps({"message": message}))
  sys.exit(0)
gif = Image.open(sys.argv[1])
frames = []
for i in range(gif.n_frames):
  gif.seek(i)
  frames.append(np.asarray(gif.convert("RGB"), dtype=np.float32))
print(json.dumps({"message": message, "n_frames": gif.n_frames, "size": gif.size,
                  "duration": gif.info["duration"], "std": [float(f.std()) for f in frames],
                  "step_change": float(np.abs(frames[1] - frames[0]).mean()),
                  "episode_change": float(np.abs(frames[3] - frames[0]).mean())}))
"""


@pytest.mark.skipif(not headless_gl.egl_available(), reason="libEGL does not load here")
def test_the_video_renders_the_recorded_states(tmp_path):
  root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
  env = dict(os.environ, MUJOCO_GL="egl", PYTHONPATH=root)
  path = tmp_path / "episodes.gif"
  out = subprocess.run([sys.executable, "-c", _RENDER_SCRIPT, str(path)], env=env,
                       capture_output=True, text=True, timeout=300)
  assert out.returncode == 0, out.stderr[-2000:]
  got = json.loads(out.stdout.strip().splitlines()[-1])
  if got["message"].startswith("no video: rendering is unavailable"):
    pytest.skip(f"libEGL loads but cannot render here: {got['message']}")
  # 2 episodes x steps 0, 2, 4 (every=2), each frame shown for 0.1 s x 2
  assert got["n_frames"] == 6 and got["size"] == [80, 60] and got["duration"] == 200
  assert got["message"] == "video: episodes.gif, 2 episodes of residual_hybrid (peg 20 mm)"
  assert min(got["std"]) > 1.0                  # a lit scene, not a blank frame
  assert got["step_change"] > 0.5 and got["episode_change"] > 0.5   # frames follow qpos


def test_the_report_says_why_there_is_no_video(monkeypatch):
  monkeypatch.setenv("MUJOCO_GL", "disable")
  message = residual_report.render_video({"overrides": {}}, "/nonexistent/video.gif", None)
  assert message.startswith("no video: rendering is disabled here (MUJOCO_GL=disable")
