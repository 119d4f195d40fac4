"""MuJoCo's GL backend is chosen so that `import mujoco` cannot fail for want of libEGL."""

import ctypes

import pytest

from train import headless_gl, residual_report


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


def test_the_report_says_why_there_is_no_video(monkeypatch):
  monkeypatch.setenv("MUJOCO_GL", "disable")
  message = residual_report.render_video({"overrides": {}}, "/nonexistent/video.gif", None)
  assert message.startswith("no video: rendering is disabled here (MUJOCO_GL=disable")
