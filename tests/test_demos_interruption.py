"""mjx_tactile.demos under bad input and interruption: an existing --out is refused unless
a flag says what to do, Ctrl-C and SIGKILL leave a dataset that is complete or refused by
every loader, user errors are one line without a traceback.

The fast tests replace the jitted expert rollout by synthetic episodes of the env's declared
shapes, so that they exercise the real generate() bookkeeping without a compile; the kill
test (slow) runs the real CLI in a subprocess."""

import dataclasses
import json
import os
import random
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from mjx_tactile import compilation_cache, demos
from mjx_tactile.datasets import episodes as ep
from mjx_tactile.datasets import manifest, retarget, sources, windows

TINY = ["--set", "episode_length=10", "ctrl_dt=0.1"]


@pytest.fixture
def fake_rollout(monkeypatch):
  """generate() with synthetic episodes (seed- and index-dependent) instead of the jitted
  expert; `interrupt_at` (a list) raises KeyboardInterrupt on writing that episode index."""
  interrupt_at = []
  monkeypatch.setattr(compilation_cache, "enable", lambda *a, **k: "")

  class Run:
    def lower(self, keys):
      return self

    def compile(self):
      return lambda keys: None


  def episodes(demo, env, body, first, seed, config):
    shapes = demos.declared_shapes(env, sources.get("PegInsertion"))
    for index in range(first, first + 64):
      rng = np.random.default_rng([seed, index])
      t = 12 + index % 3
      episode = {"observations/tactile": {}, "observations/tactile_image": {}}
      for key, shape in shapes.items():
        value = rng.normal(size=(t, *shape))
        if key == "phase":
          value = np.zeros(t, np.int32)
        if key.startswith("observations/tactile_image/"):
          value = rng.integers(0, 255, (t, *shape), dtype=np.uint8)
        group, _, pad = key.rpartition("/")
        if group in episode:
          episode[group][pad] = value
        else:
          episode[key] = value
      attrs = {"scene": "PegInsertion", "config": config, "embodiment": body.name,
               "seed": int(seed), "episode_index": index, "success": bool(index % 2 == 0),
               "fps": 10.0, "tactile_fps": 10.0, "hole_pos": [0.004, 0.0, 0.0]}
      yield episode, attrs

  peg = sources.get("PegInsertion")
  monkeypatch.setitem(sources.SOURCES, "PegInsertion", dataclasses.replace(
      peg, make_run=lambda env, cfg, steps: Run(), record=episodes))
  monkeypatch.setattr(sources, "TELEOPERATION", dataclasses.replace(
      sources.TELEOPERATION, make_run=lambda env, cfg, steps: Run(), record=episodes))
  write = ep.write_episode

  def write_or_interrupt(path, episode, attrs):
    if attrs["episode_index"] in interrupt_at:
      raise KeyboardInterrupt
    write(path, episode, attrs)

  monkeypatch.setattr(demos.episode_files, "write_episode", write_or_interrupt)
  return interrupt_at


def _cli(capsys, *args):
  code = demos.main([*args, *TINY])
  captured = capsys.readouterr()
  return code, captured.out, captured.err


def _assert_refused_by_every_loader(directory, match):
  with pytest.raises(manifest.DatasetError, match=match):
    manifest.check_dataset(directory)
  with pytest.raises(manifest.DatasetError, match=match):
    retarget.load_robot_rate(directory, ctrl_dt=0.2, action_scale=0.002, successful_only=False)
  files = ep.episode_files(directory) if os.path.isdir(directory) else []
  if files:
    with pytest.raises(manifest.DatasetError, match=match):
      windows.load_windows(files, 4, "left")
  assert manifest.validate_dataset(directory) != []


def _assert_complete(directory, episodes):
  files = manifest.check_dataset(directory)
  assert len(files) == episodes
  assert manifest.validate_dataset(directory) == []
  index = json.load(open(os.path.join(directory, "metadata.json")))
  summary = json.load(open(os.path.join(directory, "summary.json")))
  assert index["num_episodes"] == summary["episodes"] == episodes
  demos_ = retarget.load_robot_rate(directory, ctrl_dt=0.2, action_scale=0.002,
                                    successful_only=False)
  assert len(demos_.length) == episodes
  assert windows.load_windows(files, 4, "left")["episode"].max() == episodes - 1


@pytest.mark.slow
def test_an_existing_dataset_is_refused_unless_a_flag_says_what_to_do(tmp_path, capsys,
                                                                     fake_rollout):
  out = str(tmp_path / "d")
  assert _cli(capsys, "--out", out, "--episodes", "3", "--batch", "2", "--seed", "1")[0] == 0
  _assert_complete(out, 3)
  before = json.load(open(os.path.join(out, manifest.MANIFEST)))
  code, _, err = _cli(capsys, "--out", out, "--episodes", "2", "--seed", "2")
  assert code == 2 and "already holds a complete dataset (3 episodes)" in err
  assert "--append" in err and "--overwrite" in err and "Traceback" not in err
  assert json.load(open(os.path.join(out, manifest.MANIFEST))) == before   # untouched
  # --overwrite with another seed and fewer episodes: no stale episode of seed 1 stays
  assert _cli(capsys, "--out", out, "--episodes", "2", "--seed", "2", "--overwrite")[0] == 0
  _assert_complete(out, 2)
  assert not os.path.exists(os.path.join(out, "episode_00002.hdf5"))
  assert all(ep.read_episode(f)[1]["seed"] == 2 for f in ep.episode_files(out))
  # --append keeps the settings: episodes 2 and 3 follow, with the same seed
  code, _, err = _cli(capsys, "--out", out, "--append", "--episodes", "2", "--seed", "5")
  assert code == 2 and "seed: dataset 2, asked 5" in err
  assert _cli(capsys, "--out", out, "--append", "--episodes", "2")[0] == 0
  _assert_complete(out, 4)
  assert [ep.read_episode(f)[1]["episode_index"] for f in ep.episode_files(out)] == [0, 1, 2, 3]
  assert json.load(open(os.path.join(out, "summary.json")))["generated"] == 2


def test_ctrl_c_keeps_what_was_written_says_how_to_resume_and_resume_finishes(
    tmp_path, capsys, fake_rollout):
  out = str(tmp_path / "d")
  fake_rollout.append(2)
  code, _, err = _cli(capsys, "--out", out, "--episodes", "4", "--batch", "1")
  assert code == 130 and "Traceback" not in err
  assert err.strip().splitlines()[-1] == (
      f"interrupted: 2 of 4 episodes kept in {out}, which has no manifest.json and is refused "
      f"by every loader until resumed: python -m mjx_tactile.demos --out {out} --resume")
  _assert_refused_by_every_loader(out, "resume it with: python -m mjx_tactile.demos --out")
  code, _, err = _cli(capsys, "--out", out, "--episodes", "4")
  assert code == 2 and "--resume" in err
  fake_rollout.clear()
  code, _, err = _cli(capsys, "--out", out, "--resume")
  assert code == 0 and "2 of 4 episodes in" in err and "making 2" in err
  _assert_complete(out, 4)
  code, _, err = _cli(capsys, "--out", out, "--resume")   # complete: nothing to do
  assert code == 0 and "nothing to resume" in err
  code, _, err = _cli(capsys, "--out", out, "--resume", "--episodes", "6")
  assert code == 2 and "--resume makes the 4 episodes" in err and "then --append" in err


def test_temporary_files_of_a_killed_write_are_removed_on_start_and_reported(
    tmp_path, capsys, fake_rollout):
  out = str(tmp_path / "d")
  fake_rollout.append(1)
  _cli(capsys, "--out", out, "--episodes", "3", "--batch", "1")
  orphan = os.path.join(out, "episode_00001.hdf5.x7k2.tmp")   # as SIGKILL leaves it
  with open(orphan, "wb") as f:
    f.write(bytes(400_000))
  capsys.readouterr()
  assert demos.main(["--validate", out]) == 1
  assert f"note: {orphan}: a temporary file" in capsys.readouterr().out
  fake_rollout.clear()
  code, _, err = _cli(capsys, "--out", out, "--resume")
  assert code == 0 and f"removed {orphan} (0.4 MB), left by an interrupted write" in err
  assert manifest.temporary_files(out) == []
  _assert_complete(out, 3)


def test_a_directory_holding_only_a_killed_first_write_is_new(tmp_path, capsys, fake_rollout):
  out = tmp_path / "d"
  out.mkdir()
  (out / "generation.json.ab12.tmp").write_text("{")
  code, _, err = _cli(capsys, "--out", str(out), "--episodes", "1")
  assert code == 0 and "generation.json.ab12.tmp (0.0 MB), left by an interrupted write" in err
  _assert_complete(str(out), 1)


def test_a_corrupt_episode_is_regenerated_on_resume_not_kept(tmp_path, capsys, fake_rollout):
  out = str(tmp_path / "d")
  fake_rollout.append(2)
  _cli(capsys, "--out", out, "--episodes", "3", "--batch", "1")
  with open(os.path.join(out, "episode_00001.hdf5"), "r+b") as f:
    f.seek(2048)
    f.write(bytes(2000))
  fake_rollout.clear()
  code, _, err = _cli(capsys, "--out", out, "--resume")
  assert code == 0 and "regenerating" in err and "episode_00001.hdf5" in err
  _assert_complete(out, 3)


@pytest.mark.parametrize("args,code,message", [
    (["--set", "scene.nope=1"], 2, "unknown config key 'scene.nope'; valid keys under scene"),
    (["--set", "tactile.normal_stiffness=-1"], 2, "tactile.normal_stiffness must be > 0"),
    (["--set", "scene.solver_iterations=0"], 2, "scene.solver_iterations must be an integer >= 1"),
    (["--set", "ctrl_dt"], 2, "--set expects key=value, got 'ctrl_dt'"),
    (["--expert", "contact_speed=0"], 2, "expert.contact_speed must be > 0"),
    (["--env", "ZipTieInsertion", "--embodiment", "demonstrator"], 2,
     "--embodiment applies to PegInsertion only; ZipTieInsertion records its floating"),
    (["--env", "VelcroFastening", "--replay"], 2,
     "--replay replays on the robot embodiment, which only PegInsertion has"),
])
def test_user_errors_are_one_line_without_traceback(tmp_path, capsys, fake_rollout, args, code,
                                                    message):
  out = str(tmp_path / "d")
  got = demos.main(["--out", out, *args])
  err = capsys.readouterr().err
  assert got == code and message in err and "Traceback" not in err
  assert len(err.strip().splitlines()) == 1
  assert not os.path.exists(out)
  with pytest.raises(ValueError, match=message.split(";")[0].replace("[", r"\[")):
    demos.main(["--out", out, "--debug", *args])


def test_an_out_that_is_a_file_or_another_directory_or_unwritable_is_refused(
    tmp_path, capsys, fake_rollout, monkeypatch):
  file = tmp_path / "notes.txt"
  file.write_text("mine")
  code, _, err = _cli(capsys, "--out", str(file))
  assert code == 2 and f"--out {file} is a file; give a directory" in err
  (tmp_path / "other").mkdir()
  (tmp_path / "other" / "thesis.tex").write_text("mine")
  code, _, err = _cli(capsys, "--out", str(tmp_path / "other"), "--overwrite")
  assert code == 2 and "holds no dataset" in err
  assert (tmp_path / "other" / "thesis.tex").read_text() == "mine"
  legacy = tmp_path / "legacy"
  legacy.mkdir()
  (legacy / "episode_00000.hdf5").write_bytes(b"old")
  code, _, err = _cli(capsys, "--out", str(legacy), "--append", "--episodes", "1")
  assert code == 2 and "no generation.json" in err and "--overwrite" in err
  # a read-only directory (root ignores modes, so the refusal of the write is simulated)
  def refuse(directory, plan):
    raise PermissionError(13, "Permission denied", os.path.join(directory, manifest.PLAN))
  monkeypatch.setattr(demos.manifests, "write_plan", refuse)
  code, _, err = _cli(capsys, "--out", str(tmp_path / "ro" / "d"))
  assert code == 1 and "generation.json: Permission denied; fix its permissions" in err
  assert "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_validate_never_crashes_and_names_the_fix(tmp_path, capsys):
  out = tmp_path / "d"
  out.mkdir()
  (out / "episode_00000.hdf5").write_bytes(bytes(5000))
  (out / "metadata.json").write_text("[1, 2, 3]")
  assert demos.main(["--validate", str(out)]) == 1
  printed = capsys.readouterr().out.splitlines()
  assert any(line.startswith(f"{out / 'episode_00000.hdf5'}: not a readable HDF5 file")
             for line in printed)
  assert f"{out / 'metadata.json'}: expected a JSON object, got a list" in printed
  assert printed[-1].startswith(f"{out}: regenerate it with")


def test_ensure_demos_refuses_an_interrupted_or_other_dataset(tmp_path, capsys, fake_rollout):
  from configs import residual as residual_config
  from train import peg_memory
  out = str(tmp_path / "d")
  fake_rollout.append(1)
  _cli(capsys, "--out", out, "--episodes", "2", "--embodiment", "demonstrator")
  cfg = residual_config.get_config()
  cfg.demos.dir, cfg.demos.episodes, cfg.demos.generate = out, 2, True
  with pytest.raises(manifest.DatasetError, match=f"resume it with: .* --out {out} --resume"):
    peg_memory.ensure_demos(cfg, audio=False, progress=False)   # never trains on 1 of 2
  fake_rollout.clear()
  assert _cli(capsys, "--out", out, "--resume")[0] == 0
  peg_memory.ensure_demos(cfg, audio=False, progress=False)
  cfg.demos.episodes = 16
  with pytest.raises(ValueError, match="demos.episodes: dataset 2, config 16"):
    peg_memory.ensure_demos(cfg, audio=False, progress=False)
  cfg.demos.episodes, cfg.demos.demonstrator = 2, "teleoperation"
  with pytest.raises(ValueError, match="demos.demonstrator: dataset 'scripted', config "
                                       "'teleoperation'"):
    peg_memory.ensure_demos(cfg, audio=False, progress=False)


def _run_and_kill(command, out, when, env):
  """Start `command` and SIGKILL it at `when`: ("time", s) s after the start, ("file", k, s)
  s after the k-th new file of `out` landed, ("tmp", k) as soon as the k-th temporary file of
  an atomic write is seen (inside that write). Returns True if killed, False if it ended."""
  before = set(os.listdir(out)) if os.path.isdir(out) else set()
  process = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL, start_new_session=True)
  start, fired, temporaries = time.monotonic(), None, set()
  while process.poll() is None:
    names = set(os.listdir(out)) if os.path.isdir(out) else set()
    temporaries |= {n for n in names if n.endswith(".tmp")}
    new = [n for n in names - before if not n.endswith(".tmp")]
    now = time.monotonic()
    if fired is None and (when[0] == "time" or (when[0] == "file" and len(new) >= when[1])):
      fired = now
    if (fired is not None and now - fired >= when[-1]) or (
        when[0] == "tmp" and len(temporaries) >= when[1]):
      os.kill(process.pid, signal.SIGKILL)
      process.wait()
      return True
    if now - start > 900:
      os.kill(process.pid, signal.SIGKILL)
      pytest.fail(f"{command} ran for 15 minutes")
    time.sleep(0.005)
  assert process.returncode == 0, f"{command} failed with {process.returncode}"
  return False


@pytest.mark.slow
def test_sigkill_at_random_points_leaves_a_complete_or_refused_dataset(tmp_path):
  """6 SIGKILLs at random points of a tiny generation (3 episodes, one per batch): at a
  random time, just after a random file landed, or inside a random atomic write. A killed
  directory is resumed by the next run, itself killed at random. After every run the
  dataset is complete, or refused by every loader with a message: never a silent partial."""
  rng = random.Random(61)
  env = dict(os.environ, PYTHONUNBUFFERED="1")
  # a persistent compilation cache: one run compiles the expert rollout, the others load it
  env.setdefault(compilation_cache.ENV_VAR, compilation_cache.DEFAULT_DIR)
  base = [sys.executable, "-m", "mjx_tactile.demos", "--episodes", "3", "--batch", "1", *TINY]
  t, wall = time.monotonic(), time.time()
  warm = str(tmp_path / "warm")
  assert not _run_and_kill(base + ["--out", warm], warm, ("file", 99, 0), env)   # fills the
  whole = time.monotonic() - t                                                  # cache
  _assert_complete(warm, 3)
  # a run traces its rollout for most of its first ~15 s and writes only its plan then:
  # timed kills fall from just before its first episode lands to its end
  first_file = min(os.path.getmtime(os.path.join(warm, n)) for n in os.listdir(warm)
                   if n.startswith("episode_")) - wall
  out, outcomes = str(tmp_path / "d0"), []
  for kill in range(6):   # 20, 12, then 8 until 2026-12-24 (185 s of the full suite's 29 min)
    resume = demos.dataset_state(out) == "incomplete"
    if demos.dataset_state(out) == "complete":
      out = str(tmp_path / f"d{kill}")
    command = base + ["--out", out] + (["--resume"] if resume else [])
    when = rng.choice([("time", rng.uniform(0.8 * first_file, whole)),
                       ("file", rng.randint(1, 8), rng.choice([0.0, rng.uniform(0, 1.0)])),
                       ("tmp", rng.randint(1, 8))])
    killed = _run_and_kill(command, out, when, env)
    orphans = manifest.temporary_files(out)
    state = demos.dataset_state(out)
    outcomes.append((when, resume, killed, len(orphans), state))
    if state == "complete":
      _assert_complete(out, 3)
    else:
      assert state in ("absent", "incomplete"), outcomes
      _assert_refused_by_every_loader(out, "not a complete dataset")
  if demos.dataset_state(out) == "incomplete":
    assert not _run_and_kill(base + ["--out", out, "--resume"], out, ("file", 99, 0), env)
    _assert_complete(out, 3)
    assert manifest.temporary_files(out) == []
  print(f"warm run {whole:.0f} s, first file at {first_file:.0f} s; (when, resumed, killed, "
        "temporaries left, state):", outcomes)
  assert sum(o[2] for o in outcomes) >= 4, outcomes   # most runs were really killed


def test_tameso_memory_is_one_robot_dataset_per_peg_recorded_with_the_soft_wrist(
    tmp_path, capsys, fake_rollout):
  from configs import tameso as tameso_config
  from train import peg_memory
  cfg = tameso_config.get_config()
  cfg.demos.update(dir=str(tmp_path / "memory"), peg_sizes=(0.015, 0.020), episodes=3, batch=3)
  commands = peg_memory.ensure_demos(cfg, audio=False, progress=False, job="tameso").split("; ")
  capsys.readouterr()
  dirs = [str(tmp_path / "memory" / "peg_15mm"), str(tmp_path / "memory" / "peg_20mm")]
  assert peg_memory.dataset_dirs(cfg) == dirs
  for i, (directory, size) in enumerate(zip(dirs, (0.015, 0.020))):
    plan = manifest.read_plan(directory)
    assert plan["overrides"] == {"scene.soft_wrist": True, "scene.peg_size": size}
    assert (plan["embodiment"], plan["demonstrator"], plan["seed"]) == ("robot",
                                                                        "teleoperation", i)
    # the command the job prints makes the same dataset from the CLI
    again = str(tmp_path / f"cli_{i}")
    args = commands[i].split()[3:]
    args[args.index("--out") + 1] = again
    assert demos.main(args) == 0
    capsys.readouterr()
    fixed = lambda p: {k: p[k] for k in demos.FIXED + ("episodes", "demonstrator")}
    assert fixed(manifest.read_plan(again)) == fixed(plan)
  memory = retarget.load_robot_rate(dirs, ctrl_dt=0.1, action_scale=0.004)
  one = [retarget.load_robot_rate(d, ctrl_dt=0.1, action_scale=0.004) for d in dirs]
  assert len(memory.length) == sum(len(m.length) for m in one) == 4   # episodes 0 and 2 of 3
  np.testing.assert_array_equal(memory.action[len(one[0].length), :one[1].length[0]],
                                one[1].action[0, :one[1].length[0]])
  text = peg_memory.memory_distribution(cfg)
  assert text.startswith("pegs 15 and 20 mm (3 demonstrations each), hole offset ")
  assert text.endswith("soft wrist on")
  # the same directories under a rigid wrist are another memory: refused, naming the change
  cfg.env.soft_wrist = False
  assert peg_memory.recording_overrides(cfg)[0] == {"scene.peg_size": 0.015}
  with pytest.raises(ValueError, match=r"peg_15mm was made with other settings \(scene: "
                                       r"dataset \{'scene.peg_size': 0.015, "
                                       r"'scene.soft_wrist': True\}, config \{'scene.peg_size': "
                                       r"0.015, 'scene.soft_wrist': False\}"):
    peg_memory.ensure_demos(cfg, audio=False, progress=False, job="tameso")
  # a demonstrator's hand has no soft wrist, whatever the robot's
  cfg.env.soft_wrist, cfg.demos.embodiment, cfg.demos.peg_sizes = True, "demonstrator", ()
  assert peg_memory.recording_overrides(cfg) == [{}]
  cfg.demos.peg_sizes = (0.015, 15.0)
  with pytest.raises(ValueError, match=r"demos.peg_sizes must be peg diameters in m"):
    peg_memory.ensure_demos(cfg, audio=False, progress=False)
