"""train.residual, the main job: its CLI, its workdir, its stages in order, and the
masked-trajectory-encoder prior it trains."""

import json
import os
import pathlib
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from configs import residual as residual_config
from mjx_tactile.datasets import windows
from tests.residual_fixtures import synthetic_demos
from train import peg_memory, residual, run_directory

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_cli_refuses_unknown_keys_listing_the_valid_ones():
  cfg = residual_config.get_config()
  with pytest.raises(SystemExit, match=r"'ppo.num_env'; valid keys under ppo: .*ppo.num_envs"):
    peg_memory.check_override_keys(["--config.ppo.num_env=3"], cfg)
  with pytest.raises(SystemExit, match="unknown config key 'bogus'; valid keys: .*ppo.num_envs"):
    peg_memory.check_override_keys(["--config.bogus=1"], cfg)
  peg_memory.check_override_keys(["--config.ppo.num_envs=8", "--resume"], cfg)


def test_missing_dataset_message_gives_the_exact_command(tmp_path):
  cfg = residual_config.get_config()
  cfg.demos.dir = str(tmp_path / "none")
  cfg.demos.generate = False
  with pytest.raises(FileNotFoundError, match=r"python -m mjx_tactile\.demos --env PegInsertion "
                     r"--embodiment demonstrator --episodes 16 --batch 16 --out .*none"):
    peg_memory.ensure_demos(cfg, audio=False, progress=False)
  cfg.demos.demonstrator = "teleoperation"
  with pytest.raises(FileNotFoundError, match=r"--out .*none --demonstrator teleoperation"):
    peg_memory.ensure_demos(cfg, audio=False, progress=False)


@pytest.mark.slow   # trains the masked trajectory encoder twice
def test_encoder_checkpoint_of_another_config_is_refused_naming_the_key(tmp_path):
  cfg = residual_config.get_config()
  cfg.workdir = str(tmp_path)
  enc = cfg.prior.encoder_config
  enc.update(epochs=1, batch_size=8, log_every=1, checkpoint_every=1)
  enc.model.update(content_dim=8, spatial_dim=8, layers=1, heads=2, ffn_dim=8, window=3)
  cfg.task.history = 3
  cfg.task.reward.ot_window = 3
  demos = synthetic_demos(np.random.default_rng(5), d=5, t=6)
  encoder = peg_memory.train_encoder(cfg, demos, ctrl_dt=0.1)
  assert encoder.window == 3
  memory = windows.memory_windows(demos, 3, encoder.pad)
  features = encoder.encode(jax.tree.map(jnp.asarray, memory))
  assert features.shape == (30, 16) and np.isfinite(np.asarray(features)).all()
  cfg.prior.encoder_config.model.layers = 2
  with pytest.raises(ValueError, match=r"model\.layers: checkpoint 1, config 2"):
    peg_memory.train_encoder(cfg, demos, ctrl_dt=0.1)


def test_a_workdir_of_another_config_is_refused_naming_the_key(tmp_path):
  cfg = residual_config.get_config()
  run_directory.claim(str(tmp_path), cfg, residual.FIXED_KEYS, "workdir")
  run_directory.claim(str(tmp_path), cfg, residual.FIXED_KEYS, "workdir")   # the same config: fine
  cfg.ppo.num_envs = 64
  with pytest.raises(ValueError, match=r"ppo\.num_envs: workdir 32, config 64"):
    run_directory.claim(str(tmp_path), cfg, residual.FIXED_KEYS, "workdir")
  # another memory is another run: its robot-rate copy and encoder would be stale
  cfg.ppo.num_envs, cfg.demos.dir = 32, "data/other"
  with pytest.raises(ValueError, match=r"demos\.dir: workdir 'data/peg_demonstrator', config "
                                       r"'data/other'"):
    run_directory.claim(str(tmp_path), cfg, residual.FIXED_KEYS, "workdir")
  cfg.demos.dir = "data/peg_demonstrator"
  # a workdir made before demos.peg_sizes existed had the default peg: it resumes; another
  # peg list does not
  path = tmp_path / "config.json"
  saved = json.loads(path.read_text())
  del saved["demos"]["peg_sizes"]
  path.write_text(json.dumps(saved))
  run_directory.claim(str(tmp_path), cfg, residual.FIXED_KEYS, "workdir")
  path.write_text(json.dumps(saved))
  cfg.demos.peg_sizes = (0.015,)
  with pytest.raises(ValueError, match=r"demos\.peg_sizes: workdir \[\], config \[0\.015\]"):
    run_directory.claim(str(tmp_path), cfg, residual.FIXED_KEYS, "workdir")


@pytest.mark.slow   # two subprocesses that import the job (~12 s on 2 cores)
def test_the_cli_prints_a_user_error_as_one_line_without_a_traceback(tmp_path):
  command = [sys.executable, "-m", "train.residual", "--config=configs/residual.py",
             f"--config.workdir={tmp_path / 'run'}", "--config.ppo.num_timesteps=-5"]
  out = subprocess.run(command, capture_output=True, text=True, cwd=ROOT, timeout=300,
                       env={**os.environ, "JAX_PLATFORMS": "cpu"})
  assert out.returncode == 2
  errors = [line for line in out.stderr.splitlines() if "[residual]" in line]
  assert errors == ["[residual] error: ppo.num_timesteps must be > 0, got -5 "
                    "(--debug shows the traceback)"]
  assert "Traceback" not in out.stderr
  debug = subprocess.run(command + ["--debug"], capture_output=True, text=True, cwd=ROOT,
                         timeout=300, env={**os.environ, "JAX_PLATFORMS": "cpu"})
  assert debug.returncode != 0 and "Traceback" in debug.stderr


def test_a_bad_ppo_size_is_refused_before_the_workdir_is_claimed(tmp_path):
  cfg = residual_config.get_config()
  cfg.workdir = str(tmp_path / "run")
  cfg.ppo.num_timesteps = -5
  with pytest.raises(ValueError, match="num_timesteps"):
    residual.run(cfg, progress=False)
  assert not (tmp_path / "run" / "config.json").exists()   # a corrected rerun is not refused


def test_run_clears_jax_caches_after_each_trained_variant(tmp_path, monkeypatch):
  """XLA:CPU maps every executable into the process; seven variants' PPO programs once
  exceeded Linux's 65,530 mappings, so `run` drops compiled programs between variants."""
  cfg = residual_config.get_config()
  cfg.workdir = str(tmp_path)
  cfg.variants = ("prior", "residual_task", "residual_hybrid", "ppo")
  cfg.evaluation.compile_during_ppo = False   # the next test covers the thread
  calls = []
  monkeypatch.setattr(residual.peg_memory, "ensure_demos", lambda *a, **k: "cmd")
  monkeypatch.setattr(residual.peg_memory, "build_prior", lambda *a, **k: None)
  monkeypatch.setattr(residual.task, "env_for_variant", lambda *a, **k: None)
  monkeypatch.setattr(residual.ppo, "train",
                      lambda env, cfg, run_dir, name, *a, **k:
                      calls.append(name) or {"variant": name})
  monkeypatch.setattr(residual.jax, "clear_caches", lambda: calls.append("clear"))
  monkeypatch.setattr(residual.residual_evaluation, "evaluate_all",
                      lambda *a, **k: calls.append("evaluate") or {"results": [], "video": None})
  monkeypatch.setattr(residual.residual_report, "write", lambda *a, **k: None)
  report = residual.run(cfg, progress=False)
  assert calls == ["residual_task", "clear", "residual_hybrid", "clear", "ppo", "clear",
                   "evaluate"]
  assert [s["variant"] for s in report["training"]] == ["residual_task", "residual_hybrid", "ppo"]


@pytest.mark.parametrize("job,config", [("train.masked_encoder", "configs/masked_encoder.py"),
                                        ("train.byol", "configs/byol_tactile.py")])
def test_every_job_cli_prints_a_missing_dataset_as_one_line(tmp_path, job, config):
  command = [sys.executable, "-m", job, f"--config={config}",
             f"--config.data_dir={tmp_path / 'none'}", f"--config.workdir={tmp_path / 'run'}"]
  out = subprocess.run(command, capture_output=True, text=True, cwd=ROOT, timeout=300,
                       env={**os.environ, "JAX_PLATFORMS": "cpu"})
  assert out.returncode == 2, out.stderr[-2000:]
  name = job.split(".")[1]
  errors = [line for line in out.stderr.splitlines() if line.startswith(f"[{name}] error:")]
  assert len(errors) == 1 and str(tmp_path / "none") in errors[0]
  assert "python -m mjx_tactile.demos" in errors[0] and "Traceback" not in out.stderr


@pytest.mark.parametrize("fails", [False, True])
def test_evaluators_compile_in_a_thread_beside_ppo_and_its_error_is_raised(tmp_path,
                                                                          monkeypatch, fails):
  """compile_during_ppo: the evaluators compile in another thread while PPO trains; run
  waits for them before it first clears JAX's caches and hands them to evaluate_all, and
  an error of that thread is raised in the main one."""
  import threading
  cfg = residual_config.get_config()
  cfg.workdir = str(tmp_path)
  cfg.variants = ("prior", "residual_task", "residual_hybrid")
  cfg.evaluation.compile_during_ppo = True
  calls, compiled, threads = [], threading.Event(), []
  monkeypatch.setattr(residual.peg_memory, "ensure_demos", lambda *a, **k: "cmd")
  monkeypatch.setattr(residual.peg_memory, "build_prior", lambda *a, **k: None)
  monkeypatch.setattr(residual.task, "env_for_variant", lambda *a, **k: None)
  monkeypatch.setattr(residual.residual_evaluation, "scene_evaluators",
                      lambda cfg, variants, priors: ["scene"])

  def compile_scene_evaluators(cfg, scenes):
    threads.append(threading.current_thread())
    compiled.wait(10)   # still compiling while PPO trains
    if fails:
      raise MemoryError("compiling the evaluator")
    calls.append("compiled")
    return 1.0
  monkeypatch.setattr(residual.residual_evaluation, "compile_scene_evaluators",
                      compile_scene_evaluators)

  def train(env, cfg, run_dir, name, *a, **k):
    calls.append(name)
    compiled.set()
    return {"variant": name}
  monkeypatch.setattr(residual.ppo, "train", train)
  monkeypatch.setattr(residual.jax, "clear_caches", lambda: calls.append("clear"))
  monkeypatch.setattr(residual.residual_evaluation, "evaluate_all",
                      lambda *a, **k: calls.append(("evaluate", a[-1])) or {"results": [],
                                                                          "video": None})
  monkeypatch.setattr(residual.residual_report, "write", lambda *a, **k: None)
  if fails:
    with pytest.raises(MemoryError, match="compiling the evaluator"):
      residual.run(cfg, progress=False)
    assert calls == ["residual_task"]
  else:
    residual.run(cfg, progress=False)
    assert calls == ["residual_task", "compiled", "clear", "residual_hybrid", "clear",
                     ("evaluate", ["scene"])]
  assert threads[0] is not threading.main_thread()
