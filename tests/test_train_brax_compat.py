"""The brax compat shim: the drop-in's semantics, and a real brax PPO run through it."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from train import brax_compat


def test_device_put_replicated_drop_in():
  devices = jax.local_devices()
  tree = {"w": jnp.arange(6.0).reshape(2, 3), "s": jnp.array(3)}
  out = brax_compat.device_put_replicated(tree, devices)
  assert out["w"].shape == (len(devices), 2, 3) and out["s"].shape == (len(devices),)
  for k in range(len(devices)):
    np.testing.assert_array_equal(out["w"][k], tree["w"])
  assert out["w"].sharding.device_set == set(devices)


@pytest.mark.slow
def test_brax_ppo_trains_with_the_shim(tmp_path):
  brax_compat.install()
  from brax import envs
  from brax.training.agents.ppo import train as ppo
  env = envs.get_environment("fast")
  seen = []
  ppo.train(environment=env, num_timesteps=512, episode_length=16, num_envs=8,
            batch_size=8, num_minibatches=2, unroll_length=4, num_updates_per_batch=1,
            num_evals=2, seed=0, progress_fn=lambda step, metrics: seen.append(step))
  assert seen and seen[-1] >= 512


@pytest.mark.slow
def test_brax_ppo_trains_through_the_pooled_auto_reset():
  """`ppo.reset_pool`'s path: brax PPO with PooledAutoResetWrapper (episodes of 16 steps
  in 512 env steps, so every env restarts from its pool several times)."""
  import functools

  from brax import envs
  from brax.training.agents.ppo import train as ppo

  from mjx_tactile.envs import training
  brax_compat.install()
  seen = []
  ppo.train(environment=envs.get_environment("fast"), num_timesteps=512, episode_length=16,
            num_envs=8, batch_size=8, num_minibatches=2, unroll_length=4,
            num_updates_per_batch=1, num_evals=2, seed=0, run_evals=False,
            log_training_metrics=True,
            wrap_env_fn=functools.partial(training.wrap_for_training, reset_pool=3),
            progress_fn=lambda step, metrics: seen.append((step, dict(metrics))))
  assert seen and seen[-1][0] >= 512
  losses = [v for _, m in seen for k, v in m.items() if "loss" in k]
  assert losses and np.isfinite(losses).all()


def test_the_shim_is_still_needed():
  # When this fails, jax has device_put_replicated again (or brax fixed its call): delete
  # train/brax_compat.py.
  import subprocess
  import sys
  out = subprocess.run([sys.executable, "-c",
                        "import jax; print(hasattr(jax, 'device_put_replicated'))"],
                       capture_output=True, text=True, check=True).stdout.strip()
  assert out == "False"


@pytest.mark.slow
def test_brax_ppo_runs_on_4_devices_through_the_shim_and_our_auto_reset(cpu_devices_env):
  # brax PPO pmaps over every local device; this is the path `train.residual` takes on a
  # multi-GPU host, here on 4 forced CPU devices in a fresh interpreter
  import subprocess
  import sys
  code = (
      "import jax\n"
      "assert jax.local_device_count() == 4\n"
      "from train import brax_compat; brax_compat.install()\n"
      "from brax import envs\n"
      "from brax.training.agents.ppo import train as ppo\n"
      "from mjx_tactile.envs import training\n"
      "seen = []\n"
      "ppo.train(environment=envs.get_environment('fast'), num_timesteps=1024, episode_length=16,\n"
      "          num_envs=16, batch_size=16, num_minibatches=2, unroll_length=4,\n"
      "          num_updates_per_batch=1, num_evals=2, seed=0, run_evals=False,\n"
      "          wrap_env_fn=training.wrap_for_training,\n"
      "          progress_fn=lambda step, m: seen.append((step, m.get('training/sps'))))\n"
      "print('steps', seen[-1][0])\n")
  out = subprocess.run([sys.executable, "-c", code], env=cpu_devices_env(4), capture_output=True,
                       text=True, timeout=300)
  assert out.returncode == 0, out.stderr[-3000:]
  assert int(out.stdout.split()[-1]) >= 1024
