"""The Flax trainers run data-parallel on 4 (forced CPU) devices through the same config
and match the one-device run. The device count is fixed when JAX starts, so the 4-device
run is a fresh interpreter; both runs use the same dataset and config."""

import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest

from train import data_parallel

pytestmark = pytest.mark.slow   # trains in a 4-device subprocess

RUN = textwrap.dedent("""
    import sys, jax, numpy as np
    sys.path.insert(0, "tests")
    from test_train_masked_encoder import _config, _dataset
    from train import masked_encoder as job
    data, workdir, out = sys.argv[1:4]
    cfg = _config(data, workdir, 2)
    cfg.log_every = 1
    job.train_and_evaluate(cfg, progress=False)
    rows = open(workdir + "/metrics.csv").read().splitlines()[1:]
    np.savez(out, loss=np.array([float(r.split(",")[2]) for r in rows]), devices=jax.device_count())
""")


def _train(env: dict, data: str, workdir: str, out: str):
  done = subprocess.run([sys.executable, "-c", RUN, data, workdir, out], env=env,
                        capture_output=True, text=True, timeout=600)
  if done.returncode != 0:
    pytest.fail(done.stdout[-2000:] + done.stderr[-3000:])
  return np.load(out)


def test_masked_encoder_on_4_devices_matches_1_device(tmp_path, cpu_devices_env):
  sys.path.insert(0, "tests")
  from test_train_masked_encoder import _dataset
  _dataset(tmp_path / "data")
  data = str(tmp_path / "data")
  one = _train(cpu_devices_env(1), data, str(tmp_path / "w1"), str(tmp_path / "one.npz"))
  four = _train(cpu_devices_env(4), data, str(tmp_path / "w4"), str(tmp_path / "four.npz"))
  assert int(one["devices"]) == 1 and int(four["devices"]) == 4
  assert len(one["loss"]) == len(four["loss"]) > 2
  # the first loss is computed before any update: the same function of the same params
  # and batch, split over 4 devices
  np.testing.assert_allclose(four["loss"][0], one["loss"][0], rtol=1e-5)
  # then only the order of the gradient all-reduce differs, which Adam amplifies to
  # +-learning_rate on near-zero gradients: the curves agree closely, not bit for bit
  np.testing.assert_allclose(four["loss"], one["loss"], rtol=0.05)


def test_batch_must_split_over_the_devices():
  mesh = data_parallel.data_mesh()
  data_parallel.check_batch(8 * mesh.shape["data"], mesh)
  if jax.device_count() > 1:
    with pytest.raises(ValueError, match="batch_size"):
      data_parallel.check_batch(jax.device_count() + 1, mesh)
