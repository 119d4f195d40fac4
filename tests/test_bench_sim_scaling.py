"""bench.sim_scaling's taxel grids (against C MuJoCo's own plate mesh) and its plot."""

import json
import os

import mujoco
import pytest

import mjx_tactile
from bench import sim_scaling
from mjx_tactile.scenes import layouts


@pytest.mark.parametrize("grid, pitch", [("3x3", 4e-3), ("6x4", 16e-3 / 6), ("64x48", 0.25e-3)])
def test_a_grid_fits_the_gelsight_extent_at_its_largest_pitch(grid, pitch):
  layout = layouts.get_layout(f"grid:{grid}")
  cols, rows = map(int, grid.split("x"))
  assert (layout.cols, layout.rows, layout.num_taxels) == (cols, rows, cols * rows)
  assert layout.pitch == pytest.approx(pitch)
  assert cols * layout.pitch <= 16e-3 + 1e-12 and rows * layout.pitch <= 12e-3 + 1e-12


def test_a_grid_scene_has_that_many_taxels_in_c_mujoco_and_the_proxy():
  env = mjx_tactile.make("PegInsertion", **{"scene.tactile_layout": "grid:12x9"})
  m = env.mj_model
  tactile = [s for s in range(m.nsensor) if m.sensor_type[s] == mujoco.mjtSensor.mjSENS_TACTILE]
  assert [m.mesh_vertnum[m.sensor_objid[s]] for s in tactile] == [108, 108]
  assert env.tactile_sensors.num_taxels == (108, 108)


@pytest.mark.parametrize("name", ["grid:0x3", "grid:4", "grid:axb", "papilarray"])
def test_a_bad_layout_name_lists_the_valid_ones(name):
  with pytest.raises(ValueError, match=r"tactile_layout must be one of .*grid:COLSxROWS"):
    layouts.get_layout(name)


def test_the_command_refuses_a_bad_grid_before_timing_anything(capsys):
  with pytest.raises(ValueError, match="grid:COLSxROWS"):
    sim_scaling.main(["--grids", "3x3", "0x4"])
  assert "device" not in capsys.readouterr().out


def test_the_plot_draws_both_sweeps(tmp_path):
  point = lambda sweep, layout, taxels, batch, mjx, c: dict(
      sweep=sweep, layout=layout, taxels_per_pad=taxels, start="inserting", batch=batch,
      mjx_steps_per_s=mjx, c_steps_per_s=c, device="cpu:cpu", nthread=2)
  points = [point("batch", "papillarray", 9, b, 100.0 * b, 5000.0) for b in (256, 1024, 4096)]
  points += [point("taxels", f"grid:{g}", t, 1024, 9e4, 1e6 / t)
             for g, t in (("3x3", 9), ("64x48", 3072))]
  path = str(tmp_path / "scaling.png")
  sim_scaling.plot(points, "papillarray", 1024, path)
  with open(path, "rb") as f:
    assert f.read(8) == b"\x89PNG\r\n\x1a\n"
  assert os.listdir(tmp_path) == ["scaling.png"]   # no temporary file left beside it


def test_each_point_rewrites_the_json_and_the_plot(tmp_path, monkeypatch):
  """A run cut after its first point keeps that point in both files (measure stubbed: no
  compile; the stub stops the run as a timeout would)."""
  out = str(tmp_path / "scaling")

  def measure(layout, batches, starts, steps, nthread, emit):
    emit(dict(layout=layout, taxels_per_pad=9, start=starts[0], batch=batches[0], contacts=14,
              mjx_steps_per_s=2000.0, c_steps_per_s=1000.0, seconds=0.1))
    raise KeyboardInterrupt

  monkeypatch.setattr(sim_scaling, "measure", measure)
  with pytest.raises(KeyboardInterrupt):
    sim_scaling.main(["--batches", "4", "--grids", "3x3", "--out", out])
  with open(out + ".json") as f:
    (point,) = json.load(f)
  assert (point["sweep"], point["batch"], point["mjx_steps_per_s"]) == ("batch", 4, 2000.0)
  with open(out + ".png", "rb") as f:
    assert f.read(8) == b"\x89PNG\r\n\x1a\n"
