"""Entry points start without mujoco-mjx's warp-probe lines (issue 57), with MuJoCo's GL
backend chosen before mujoco is imported (core.headless_gl)."""

import os
import subprocess
import sys
import textwrap

import pytest

from core import mjx_import

ENTRY_POINTS = ("train.residual", "train.act", "train.vttb", "train.exploratory", "bench.sim",
                "mjx_tactile.demos", "mjx_tactile.datasets.exploration")


def test_import_quietly_drops_only_the_named_lines(tmp_path, capsys, monkeypatch):
  (tmp_path / "noisy_module.py").write_text(textwrap.dedent("""
      print("Failed to import warp: No module named 'warp'")
      print("a line the user should see")
      print("Failed to import mujoco_warp: No module named 'warp'")
  """))
  monkeypatch.syspath_prepend(str(tmp_path))
  mjx_import.import_quietly("noisy_module", mjx_import.WARP_PROBE)
  assert capsys.readouterr().out == "a line the user should see\n"
  mjx_import.import_quietly("noisy_module", mjx_import.WARP_PROBE)   # loaded: no output
  assert capsys.readouterr().out == ""


@pytest.mark.slow
@pytest.mark.parametrize("module", ENTRY_POINTS)
def test_entry_point_imports_print_nothing(module):
  """`python -m <module>` imports its package first; that import must print nothing
  (mujoco-mjx alone prints two lines when warp is absent, as it is here), and MUJOCO_GL
  must be set by then: mujoco fixes its GL backend when it is imported."""
  script = (f"import {module}, os, sys, mujoco\n"
            "context = getattr(mujoco, 'GLContext', None)\n"   # fixed when mujoco was imported
            "sys.stderr.write('MUJOCO_GL=' + os.environ.get('MUJOCO_GL', '(unset)') + ' '\n"
            "                 + (context.__module__ if context else 'none'))")
  env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
  out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                       timeout=300, env=env)
  assert out.returncode == 0, out.stderr
  assert out.stdout == "" and "Failed to import" not in out.stderr, out.stdout + out.stderr
  assert out.stderr.endswith(("MUJOCO_GL=egl mujoco.egl", "MUJOCO_GL=disable none")), out.stderr
