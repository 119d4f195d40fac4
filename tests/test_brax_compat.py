"""The brax compat shim: the drop-in's semantics, and a real brax PPO run through it."""

import functools

import jax
import jax.numpy as jnp
import numpy as np

from train import brax_compat


def test_device_put_replicated_drop_in():
  devices = jax.local_devices()
  tree = {"w": jnp.arange(6.0).reshape(2, 3), "s": jnp.array(3)}
  out = brax_compat.device_put_replicated(tree, devices)
  assert out["w"].shape == (len(devices), 2, 3) and out["s"].shape == (len(devices),)
  for k in range(len(devices)):
    np.testing.assert_array_equal(out["w"][k], tree["w"])
  assert out["w"].sharding.device_set == set(devices)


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


def test_the_shim_is_still_needed():
  # When this fails, jax has device_put_replicated again (or brax fixed its call): delete
  # train/brax_compat.py.
  import subprocess
  import sys
  out = subprocess.run([sys.executable, "-c", "import jax; print(hasattr(jax, 'device_put_replicated'))"],
                       capture_output=True, text=True, check=True).stdout.strip()
  assert out == "False"
