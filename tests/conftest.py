"""Shared, session-scoped fixtures: JAX compile time dominates CPU tests, so every
compiled env function is built once and reused."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# Compiling dominates CPU tests: LLVM at -O1 compiles an env step in 36 s instead of 46 s
# on 2 cores, with the same results. (-O0 is faster still but gives NaN gradients through
# BYOL's training step, NOTES.md, Tooling.) Set before JAX starts its backend; subprocess
# tests inherit it.
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
  os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                             + " --xla_backend_optimization_level=1").strip()

import atexit  # noqa: E402
import shutil  # noqa: E402
import tempfile  # noqa: E402

import jax  # noqa: E402
import pytest  # noqa: E402

from mjx_tactile import compilation_cache  # noqa: E402

# One compilation cache per suite run, shared by the xdist controller's workers (they
# inherit the variable) and by every CLI a test starts (they read MJX_TACTILE_JAX_CACHE):
# a program compiled twice anywhere in the run (a resumed PPO run rebuilding its training
# step, a CLI compiling a fixture's env) is compiled once. A fresh directory per run keeps
# runs independent of each other and of the user's ~/.cache; its maker removes it.
SUITE_CACHE_VAR = "MJX_TACTILE_SUITE_CACHE"
if not os.environ.get(SUITE_CACHE_VAR):
  os.environ[SUITE_CACHE_VAR] = tempfile.mkdtemp(prefix="jax_cache_")
  atexit.register(shutil.rmtree, os.environ[SUITE_CACHE_VAR], ignore_errors=True)
os.environ[compilation_cache.ENV_VAR] = os.environ[SUITE_CACHE_VAR]
jax.config.update("jax_compilation_cache_dir", os.environ[SUITE_CACHE_VAR])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 2.0)

import mjx_tactile  # noqa: E402

TINY_ENV = {"ctrl_dt": 0.02, "episode_length": 40}
# Fixtures that compile the peg env's step (~35 s on 2 cores): a test using one is slow.
ENV_STEP_FIXTURES = {"env", "jit_reset", "jit_step"}


# The slowest modules, slowest first (full suite's --durations, 2026-12-24, summed per
# module, 100-300 s each). `--dist loadscope` hands the two workers whole modules in
# collection order: started first, they cannot be the last module of one worker while the
# other idles. The other modules follow in their own order.
SLOWEST_MODULES = (
    "test_train_ppo", "test_train_act", "test_train_vttb", "test_demos",
    "test_envs_peg_insertion", "test_train_exploratory", "test_demos_interruption",
    "test_zip_tie", "test_velcro", "test_peg_blowup", "test_teleoperation",
    "test_exploratory_insertion", "test_exploratory_online", "test_contour_wipe",
    "test_train_eval_retrieval", "test_envs_residual_wrapper")


def pytest_collection_modifyitems(config, items):
  del config
  for item in items:
    if ENV_STEP_FIXTURES & set(getattr(item, "fixturenames", ())):
      item.add_marker(pytest.mark.slow)
  rank = {name: i for i, name in enumerate(SLOWEST_MODULES)}
  items.sort(key=lambda item: rank.get(item.path.stem, len(rank)))   # stable


@pytest.fixture(scope="session")
def env():
  return mjx_tactile.make("PegInsertion", **TINY_ENV)


@pytest.fixture(scope="session")
def jit_reset(env):
  return jax.jit(env.reset)


@pytest.fixture(scope="session")
def jit_step(env):
  return jax.jit(env.step)


@pytest.fixture(scope="session")
def cpu_devices_env():
  """`make(devices)`: the environment for a subprocess with `devices` host CPU devices,
  keeping the suite's XLA flags."""
  def make(devices: int) -> dict:
    flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={devices}"
    return {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": os.getcwd(), "XLA_FLAGS": flags}
  return make
