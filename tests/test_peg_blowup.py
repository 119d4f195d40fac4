"""The 10 mm peg stays stable at the residual job's 5 ms physics step (issue 57), and so
does TaMeSo-bot's soft wrist.

C MuJoCo is the reference: 200 episodes from the env's own resets (random hole offsets),
each pushing the hand toward the hole and down with uniform noise on all six action
dimensions (the residual job's 4 mm and 0.02 rad per 0.1 s step, 80 steps), as a
residual policy exploring does. A blow-up is the env's: a non-finite or |qvel| > 50
state, or C MuJoCo's bad-qacc warning (it resets the data itself on one). The same probe
with the grasp's former inertia (0.01 kg, 1e-4 kg m^2) blows up in most episodes, and
with the soft wrist's former one (0.02 kg, 1e-4 kg m^2) in every episode: the controls.
"""

import functools

import jax
import mujoco
import numpy as np
import pytest

from mjx_tactile import envs

RESIDUAL_ENV = {"ctrl_dt": 0.1, "episode_length": 80, "scene.timestep": 0.005,
                "action_scale.position": 0.004, "scene.peg_size": 0.010}


# inertia only: the reset's positions, controls and mocap poses do not depend on them
ARMATURE = ("scene.grasp_armature_translation", "scene.grasp_armature_rotation",
            "scene.wrist_armature_translation", "scene.wrist_armature_rotation")


@functools.lru_cache
def _reset_states(scene: tuple, batch: int, seed: int):
  """The env's resets of `batch` episodes (host arrays), one compile per scene; a control
  that differs in armature only reuses its stable twin's."""
  env = envs.make("PegInsertion", **{**RESIDUAL_ENV, **dict(scene)})
  return jax.device_get(jax.jit(jax.vmap(env.reset))(
      jax.random.split(jax.random.PRNGKey(seed), batch)).pipeline_state)


def push_and_wiggle_blowups(overrides: dict, episodes: int, seed: int = 0,
                            reset_batch: int | None = None) -> int:
  """Blow-ups in `episodes` probes from the first `episodes` of `reset_batch` resets."""
  env = envs.make("PegInsertion", **{**RESIDUAL_ENV, **overrides})
  m, cfg = env.mj_model, env.config
  scene = tuple(sorted((k, v) for k, v in overrides.items() if k not in ARMATURE))
  starts = _reset_states(scene, max(episodes, reset_batch or 0), seed)
  hand = np.asarray(env._hand_ctrl)
  scale = np.array([cfg.action_scale.position] * 3 + [cfg.action_scale.rotation] * 3)
  tip = m.site("peg_tip").id
  substeps = int(round(cfg.ctrl_dt / m.opt.timestep))
  rng = np.random.default_rng(seed)
  d = mujoco.MjData(m)
  blowups = 0
  for e in range(episodes):
    mujoco.mj_resetData(m, d)
    d.qpos[:], d.ctrl[:] = starts.qpos[e], starts.ctrl[e]
    d.mocap_pos[:], d.mocap_quat[:] = starts.mocap_pos[e], starts.mocap_quat[e]
    mujoco.mj_forward(m, d)
    target = d.ctrl[hand].copy()
    for _ in range(cfg.episode_length):
      toward_hole = np.clip((d.mocap_pos[0, :2] - d.site_xpos[tip, :2]) / 0.004, -1, 1)
      push = np.concatenate([toward_hole, [-1.0, 0.0, 0.0, 0.0]])
      target = target + np.clip(push + rng.uniform(-1, 1, 6), -1, 1) * scale
      d.ctrl[hand] = target
      for _ in range(substeps):
        mujoco.mj_step(m, d)
      # C MuJoCo resets the data itself on a bad qacc, so its warning counts as one too
      if (d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number or not np.all(np.isfinite(d.qvel))
          or np.max(np.abs(d.qvel)) > cfg.blowup_velocity):
        blowups += 1
        break
  return blowups


@pytest.mark.slow   # ~45 s of C MuJoCo on 2 cores, ~10 s for the batched reset
def test_the_10mm_peg_never_blows_up_in_200_episodes_at_5ms():
  assert push_and_wiggle_blowups({}, 200) == 0


@pytest.mark.slow
def test_the_probe_finds_the_former_grasp_inertia_unstable(tmp_path, monkeypatch):
  monkeypatch.chdir(tmp_path)   # MuJoCo writes its instability warnings to ./MUJOCO_LOG.TXT
  former = {"scene.grasp_armature_translation": 0.01, "scene.grasp_armature_rotation": 1e-4}
  # the resets of the test above (one compile): the probe gave 168 of 200
  assert push_and_wiggle_blowups(former, 20, reset_batch=200) >= 5


@pytest.mark.slow   # ~25 s, most of it the batched reset's compile
def test_the_soft_wrist_never_blows_up_at_5ms():
  """The 10 mm peg, the grasp's hardest case; 10, 15, 20 and 25 mm each gave 0 of 100
  (NOTES, session 59), and the former wrist inertia 40 of 40."""
  assert push_and_wiggle_blowups({"scene.soft_wrist": True}, 25) == 0


@pytest.mark.slow
def test_the_probe_finds_the_former_wrist_inertia_unstable(tmp_path, monkeypatch):
  monkeypatch.chdir(tmp_path)
  former = {"scene.soft_wrist": True, "scene.wrist_armature_translation": 0.02,
            "scene.wrist_armature_rotation": 1e-4}
  # the resets of the test above: it diverges at rest, 40 of 40
  assert push_and_wiggle_blowups(former, 10, reset_batch=25) == 10
