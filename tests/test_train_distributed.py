"""train.distributed: a one-process cluster through the explicit environment variables
initialises and sees its devices; no variables, no initialisation."""

import socket
import subprocess
import sys

import pytest

from train import distributed


def test_single_process_initialises_nothing(monkeypatch):
  for k in ("JAX_COORDINATOR_ADDRESS", "SLURM_NTASKS"):
    monkeypatch.delenv(k, raising=False)
  assert distributed.maybe_initialize() is False


def test_incomplete_variables_are_named(monkeypatch):
  monkeypatch.setenv("JAX_COORDINATOR_ADDRESS", "localhost:1")
  monkeypatch.delenv("JAX_NUM_PROCESSES", raising=False)
  with pytest.raises(ValueError, match="JAX_NUM_PROCESSES"):
    distributed.maybe_initialize()


def test_explicit_variables_start_a_cluster(cpu_devices_env):
  with socket.socket() as s:
    s.bind(("localhost", 0))
    port = s.getsockname()[1]
  env = {**cpu_devices_env(2), "JAX_COORDINATOR_ADDRESS": f"localhost:{port}",
         "JAX_NUM_PROCESSES": "1", "JAX_PROCESS_ID": "0"}
  code = ("from train import distributed; import jax; assert distributed.maybe_initialize(); "
          "print(jax.process_count(), jax.process_index(), jax.device_count())")
  out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                       timeout=120)
  assert out.returncode == 0, out.stderr[-3000:]
  assert out.stdout.split()[-3:] == ["1", "0", "2"]
