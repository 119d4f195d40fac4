"""A real brax PPO run of the residual task, interrupted by Ctrl-C just after it checkpoints
the first of its two iterations, then resumed, as train.ppo documents; and the finite check
on checkpoints. (Every train() call compiles brax's training epoch anew, twice for a call
of two iterations, ~60 s each on 2 cores: brax's host callback keeps the epoch out of the
compilation cache. So the interrupted run trains one iteration and the resume the other.)"""

import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mjx_tactile
from configs import residual as residual_config
from models import retrieval_prior
from tasks import residual_insertion as task
from tests.residual_fixtures import synthetic_demos
from train import ppo, residual, residual_evaluation
from train.run_directory import RunDirectory, restore_latest


@pytest.fixture(scope="module")
def ppo_setup(tmp_path_factory):
  cfg = residual_config.get_config()
  cfg.env.ctrl_dt, cfg.env.episode_length, cfg.env.timestep = 0.02, 4, 0.002
  cfg.ppo.update(num_timesteps=80, num_envs=4, batch_size=4, num_minibatches=2, unroll_length=5,
                 num_updates_per_batch=1, num_evals=3, policy_hidden=(8,), value_hidden=(8,))
  cfg.task.reward.ot_window = 3
  cfg.task.history = 3
  base = mjx_tactile.make("PegInsertion", **residual_evaluation.env_overrides(cfg))
  demos = synthetic_demos(np.random.default_rng(0))
  prior = retrieval_prior.RetrievalPrior.create(retrieval_prior.memory_steps(demos),
                                                retrieval_prior.inputs_for("T"), k=3)
  variant = task.Variant.parse("residual_hybrid")
  env = task.env_for_variant(base, cfg.task, variant, task.Prior(prior, demos))
  workdir = str(tmp_path_factory.mktemp("residual"))
  run_dir = os.path.join(workdir, "variants", "residual_hybrid")
  save, interrupted = RunDirectory.save, []

  def ctrl_c_at_the_first_checkpoint(self, step, state):
    save(self, step, state)
    if not interrupted:             # in brax's loop, just after the checkpoint: train's
      interrupted.append(step)      # handler must not save that step again
      raise KeyboardInterrupt

  with pytest.MonkeyPatch.context() as patch:
    patch.setattr(RunDirectory, "save", ctrl_c_at_the_first_checkpoint)
    with pytest.raises(KeyboardInterrupt):
      ppo.train(env, cfg, run_dir, "residual_hybrid", residual.FIXED_KEYS, resume=False,
                progress=False)
  assert interrupted == [40]
  return cfg, env, run_dir


def _checkpoint_steps(run_dir):
  return sorted(int(s) for s in os.listdir(os.path.join(run_dir, "checkpoints")) if s.isdigit())


@pytest.mark.slow   # compiles the env step and trains PPO
def test_an_interrupted_ppo_run_keeps_its_first_iteration_checkpoint(ppo_setup):
  cfg, env, run_dir = ppo_setup
  assert _checkpoint_steps(run_dir) == [40]
  assert not os.path.exists(os.path.join(run_dir, "done.json"))
  with open(os.path.join(run_dir, "metrics.csv")) as f:
    assert f.readline().startswith("env_steps,")
  _, params = ppo.load_params(cfg.ppo, env, run_dir, cfg.seed)
  assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(params))
  # the residual head starts near zero: the mean output of the initial network is small
  assert float(jnp.max(jnp.abs(params[1]["params"]["Dense_0"]["kernel"]))) < 1.0


@pytest.mark.slow   # compiles the env step and trains PPO
def test_resume_restores_the_checkpointed_params_and_trains_the_remaining_steps(ppo_setup):
  cfg, env, run_dir = ppo_setup
  _, template = ppo.init_params(cfg.ppo, env, cfg.seed)
  checkpoints = os.path.join(run_dir, "checkpoints")
  restored, step = restore_latest(checkpoints, {"params": template})
  assert step == 40
  with pytest.raises(SystemExit, match="--resume"):
    ppo.train(env, cfg, run_dir, "residual_hybrid", residual.FIXED_KEYS, resume=False,
              progress=False)
  summary = ppo.train(env, cfg, run_dir, "residual_hybrid", residual.FIXED_KEYS, resume=True,
                      progress=False)
  assert summary["resumed_from"] == 40 and summary["env_steps"] == 80
  assert summary["resume_started_from_checkpoint"] is True   # brax started from them, exactly
  assert _checkpoint_steps(run_dir) == [40, 80]   # one per iteration, 2 kept
  final, step = restore_latest(checkpoints, {"params": template})
  assert step == 80
  # warm start, as documented: training went on from the restored params (they changed)
  changed = [not np.array_equal(a, b) for a, b in zip(jax.tree.leaves(restored["params"][1]),
                                                       jax.tree.leaves(final["params"][1]))]
  assert any(changed)
  with open(os.path.join(run_dir, "done.json")) as f:
    assert json.load(f)["resumed_from"] == 40
  # a finished run is not retrained: its summary comes back as it was
  again = ppo.train(env, cfg, run_dir, "residual_hybrid", residual.FIXED_KEYS, resume=True,
                    progress=False)
  assert again == summary


def test_non_finite_params_are_never_checkpointed_and_the_last_good_one_stays(tmp_path):
  cfg = residual_config.get_config()
  run = RunDirectory(str(tmp_path), cfg, residual.FIXED_KEYS, keep=2, columns=("x",))
  good = {"w": jnp.ones(3)}
  run.save(10, good)
  with pytest.raises(FloatingPointError, match=r"step 20.*step 10"):
    run.save(20, {"w": jnp.array([1.0, jnp.nan, 0.0])})
  run.close()
  restored, step = restore_latest(str(tmp_path / "checkpoints"), good)
  assert step == 10
  np.testing.assert_array_equal(restored["w"], good["w"])


def test_bad_ppo_sizes_are_refused_naming_the_field():
  cfg = residual_config.get_config()
  cfg.ppo.num_timesteps = -5
  with pytest.raises(ValueError, match="ppo.num_timesteps must be > 0, got -5"):
    ppo.check(cfg.ppo)
  cfg = residual_config.get_config()
  cfg.ppo.batch_size = 3
  with pytest.raises(ValueError, match="ppo.batch_size x ppo.num_minibatches"):
    ppo.check(cfg.ppo)
  cfg = residual_config.get_config()
  cfg.ppo.reset_pool = -1
  with pytest.raises(ValueError, match="ppo.reset_pool must be >= 0"):
    ppo.check(cfg.ppo)


def test_ctrl_c_saves_the_latest_params_once():
  class Run:
    def __init__(self, latest):
      self.latest, self.saved = latest, []

    def latest_step(self):
      return self.latest

    def save(self, step, state):
      self.saved.append(step)
  fresh, done = Run(None), Run(40)
  assert ppo.save_on_interrupt(fresh, {"w": 1}, 40) and fresh.saved == [40]
  assert ppo.save_on_interrupt(done, {"w": 1}, 40) and done.saved == []   # already there
  assert not ppo.save_on_interrupt(Run(None), None, 0)
