"""Brax PPO on one env in its own run directory, with resume and finite checks: the
training stage of `train.residual`, usable by any PPO job.

Each run saves (normalizer, policy, value) params with orbax after every one of its
`num_evals` iterations, and on Ctrl-C (the latest iteration's). A resume restores them
and trains the remaining env steps. brax's restore is a warm start: the params are
exact, but Adam's moments restart from zero and the env and sampling keys differ from an
uninterrupted run. A finished run (`done.json`) is not retrained.
"""

import functools
import math
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
from ml_collections import config_dict
from tqdm import tqdm

from core import files
from mjx_tactile.envs import training as training_wrappers
from train import brax_compat
from train.run_directory import RunDirectory, restore_latest

CSV_COLUMNS = ("seconds", "success", "sum_reward", "length", "safety_stop")


def network_factory(ppo: config_dict.ConfigDict):
  """brax's PPO networks with the config's sizes; the policy's last layer starts near
  zero (`residual_init_scale`), so a residual starts as the prior."""
  from brax.training.agents.ppo import networks as ppo_networks
  return functools.partial(
      ppo_networks.make_ppo_networks, policy_hidden_layer_sizes=tuple(ppo.policy_hidden),
      value_hidden_layer_sizes=tuple(ppo.value_hidden), distribution_type="normal",
      noise_std_type="log", init_noise_std=ppo.init_noise_std,
      mean_kernel_init_fn=jax.nn.initializers.normal,
      mean_kernel_init_kwargs={"stddev": ppo.residual_init_scale})


def init_params(ppo: config_dict.ConfigDict, env, seed: int):
  """(networks, fresh (normalizer, policy, value) params) in brax's layout: restore
  templates, and the params of a policy that is not trained (the prior alone)."""
  from brax.training.acme import running_statistics, specs
  net = network_factory(ppo)(env.observation_size, env.action_size,
                             preprocess_observations_fn=running_statistics.normalize)
  key_policy, key_value = jax.random.split(jax.random.PRNGKey(seed))
  normalizer = running_statistics.init_state(specs.Array((env.observation_size,), jnp.float32))
  return net, (normalizer, net.policy_network.init(key_policy), net.value_network.init(key_value))


def check(ppo: config_dict.ConfigDict) -> None:
  devices = jax.device_count()   # brax pmaps over every local device of every process
  if ppo.num_timesteps <= 0:
    raise ValueError(f"ppo.num_timesteps must be > 0, got {ppo.num_timesteps}")
  if ppo.reset_pool < 0:
    raise ValueError(f"ppo.reset_pool must be >= 0 (0: a fresh start per episode), got "
                     f"{ppo.reset_pool}")
  if ppo.num_envs % devices:
    raise ValueError(f"ppo.num_envs ({ppo.num_envs}) must be a multiple of the {devices} devices")
  if (ppo.batch_size * ppo.num_minibatches) % ppo.num_envs:
    raise ValueError(f"ppo.batch_size x ppo.num_minibatches ({ppo.batch_size} x "
                     f"{ppo.num_minibatches}) must be a multiple of ppo.num_envs ({ppo.num_envs})")


def _iterations(ppo, steps_done: int) -> tuple[int, int]:
  """(iterations left, env steps per iteration). brax trains whole iterations; a resume
  keeps their size (and so the compiled program) and runs just the ones left."""
  per_training_step = ppo.batch_size * ppo.unroll_length * ppo.num_minibatches
  per_iteration = math.ceil(ppo.num_timesteps / (max(ppo.num_evals - 1, 1) * per_training_step)
                            ) * per_training_step
  return max(1, math.ceil((ppo.num_timesteps - steps_done) / per_iteration)), per_iteration


def train(env, cfg: config_dict.ConfigDict, run_dir: str, name: str, fixed: tuple[str, ...],
          resume: bool = False, progress: bool = True) -> dict:
  """brax PPO (`cfg.ppo`, `cfg.seed`, `cfg.env.episode_length`) on `env` in `run_dir`;
  returns the run's summary (also in `run_dir/done.json`)."""
  from brax.training.agents.ppo import train as brax_ppo

  brax_compat.install()
  p = cfg.ppo
  check(p)
  done_path = os.path.join(run_dir, "done.json")
  if os.path.exists(done_path):
    print(f"[ppo] {name}: already trained ({done_path}); skipping")
    return files.read_json(done_path)
  run = RunDirectory(run_dir, cfg, fixed, keep=2, columns=CSV_COLUMNS, step_column="env_steps")
  _, template = init_params(p, env, cfg.seed)
  restore, steps_done = None, 0
  if run.latest_step() is not None:
    if not resume:
      run.close()
      raise SystemExit(f"{run_dir} holds a checkpoint; pass --resume to continue it, or use "
                       "another --config.workdir")
    restore = run.restore_or({"params": template})[0]["params"]
    steps_done = int(run.latest_step())
    print(f"[ppo] {name}: resuming from env step {steps_done} (warm start: params exact, "
          "fresh optimizer state)")
  iterations_left, per_iteration = _iterations(p, steps_done)
  remaining = iterations_left * per_iteration
  bar = tqdm(total=steps_done + remaining, initial=steps_done, desc=f"PPO {name}", unit="step",
             disable=not progress)
  latest = {"params": restore, "steps": steps_done, "sps": []}
  t0 = time.perf_counter()

  def progress_fn(step, metrics):
    total = steps_done + int(step)
    row = {k: float(v) for k, v in metrics.items() if np.ndim(v) == 0}
    bad = [k for k, v in row.items() if ("loss" in k or "reward" in k) and not math.isfinite(v)]
    if bad:
      raise FloatingPointError(f"{name}: {bad} became non-finite at env step {total}; the last "
                               f"good checkpoint (step {run.latest_step()}) is kept in {run_dir}")
    run.log_tensorboard(total, row)
    if "training/sps" in row:
      latest["sps"].append(row["training/sps"])
    if "episode/success" not in row:
      return
    run.log(total, tensorboard=False, seconds=round(time.perf_counter() - t0, 2),
            **{c: row.get(f"episode/{c}", float("nan")) for c in CSV_COLUMNS[1:]})
    bar.update(total - bar.n)
    bar.set_postfix(success=f"{row['episode/success']:.2f}")

  def params_fn(step, make_policy, params):
    del make_policy
    if int(step) == 0 and restore is not None:
      # brax hands back the params it starts from: a resume must start from the checkpoint
      latest["start_exact"] = all(np.array_equal(np.asarray(a), np.asarray(b)) for a, b in
                                  zip(jax.tree.leaves(params), jax.tree.leaves(restore)))
    latest["params"], latest["steps"] = params, steps_done + int(step)
    if int(step) > 0:
      run.save(latest["steps"], {"params": params})

  try:
    _, params, _ = brax_ppo.train(
        environment=env, num_timesteps=remaining, episode_length=cfg.env.episode_length,
        wrap_env_fn=functools.partial(training_wrappers.wrap_for_training,
                                      reset_pool=p.reset_pool),
        num_envs=p.num_envs,
        batch_size=p.batch_size, num_minibatches=p.num_minibatches,
        unroll_length=p.unroll_length, num_updates_per_batch=p.num_updates_per_batch,
        learning_rate=p.learning_rate, entropy_cost=p.entropy_cost, discounting=p.discounting,
        reward_scaling=p.reward_scaling, clipping_epsilon=p.clipping_epsilon,
        max_grad_norm=p.max_grad_norm, normalize_observations=True,
        num_evals=iterations_left + 1, run_evals=False, log_training_metrics=True,
        eval_env=training_wrappers.ZeroResetEnv(env), num_eval_envs=1,
        network_factory=network_factory(p), seed=cfg.seed + steps_done, restore_params=restore,
        progress_fn=progress_fn, policy_params_fn=params_fn)
  except KeyboardInterrupt:
    bar.close()
    if save_on_interrupt(run, latest["params"], latest["steps"]):
      print(f"\n[ppo] interrupted: {name} is saved at env step {latest['steps']} in "
            f"{run_dir}; continue with --resume")
    run.close()
    raise
  except BaseException:
    run.close()
    raise
  bar.close()
  total_steps = steps_done + remaining
  if run.latest_step() != total_steps:
    run.save(total_steps, {"params": params})
  run.close()
  seconds = time.perf_counter() - t0
  # brax's per-iteration rate; the first iteration includes compilation
  steady = latest["sps"][1:] or latest["sps"]
  summary = {"variant": name, "env_steps": int(total_steps), "seconds": seconds,
             "env_steps_per_second": remaining / seconds,
             "env_steps_per_second_after_compile":
                 float(np.median(steady)) if steady else float("nan"),
             "resumed_from": steps_done,
             "resume_started_from_checkpoint": latest.get("start_exact")}
  files.write_json(done_path, summary, indent=2)
  return summary


def save_on_interrupt(run, params, steps: int) -> bool:
  """On Ctrl-C: checkpoint the latest `params` (at env step `steps`) unless that step is
  already checkpointed (orbax refuses a step twice, which would hide the interrupt);
  whether there is a checkpoint of them now."""
  if params is None or steps <= 0:
    return False
  if run.latest_step() != steps:
    run.save(steps, {"params": params})
  return True


def load_params(ppo: config_dict.ConfigDict, env, run_dir: str, seed: int):
  """(networks, the latest checkpointed params) of the PPO run in `run_dir`."""
  net, template = init_params(ppo, env, seed)
  restored, step = restore_latest(os.path.join(run_dir, "checkpoints"), {"params": template})
  if step is None:
    raise FileNotFoundError(f"no PPO checkpoint in {run_dir}/checkpoints")
  return net, restored["params"]
