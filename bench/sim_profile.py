"""Where an MJX PegInsertion physics step spends its time, stage by stage.

  python -m bench.sim_profile [--batch 16384] [--steps 20] [--start inserting]

Times the step's pipeline as cumulative prefixes (kinematics and mass matrix, then
collision, constraint rows, velocity and actuation terms, the constraint solver, the
whole `mjx.step`) on `batch` copies of one `bench.sim` start state, and reports each
stage as the difference to the prefix before it. The tactile proxy is timed on its own.

Each program repeats its prefix `steps` times on a carry that depends on the prefix's
output, so XLA cannot hoist the work out of the loop; the float sum that makes the
dependency is in every program, so it cancels in the differences.
"""

import argparse
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

import mjx_tactile
from bench.sim import _device, _timed, start_states
from mjx_tactile import mjx_internals

STAGES = (
    ("kinematics, inertia, factor M",
     (mjx.kinematics, mjx.com_pos, mjx.camlight, mjx.tendon, mjx.crb, mjx.tendon_armature,
      mjx.factor_m)),
    ("collision", (mjx.collision,)),
    ("constraint rows", (mjx.make_constraint, mjx.transmission)),
    ("velocity, actuation, smooth accel.",
     (mjx.sensor_pos, mjx.fwd_velocity, mjx.sensor_vel, mjx.fwd_actuation, mjx.fwd_acceleration)),
    ("constraint solver", (mjx.solve,)),
)


def _float_sum(tree) -> jax.Array:
  leaves = [x for x in jax.tree.leaves(tree)
            if hasattr(x, "dtype") and jnp.issubdtype(x.dtype, jnp.floating)]
  return sum(jnp.sum(x) for x in leaves)


def _repeated(fn, steps: int):
  """`data [B] -> data [B]`: `fn` applied `steps` times, each on the input with qpos
  nudged by a function of the previous output (numerically nothing: 1e-12 * tanh)."""
  def one(data):
    def body(d, _):
      out = fn(d)
      return d.replace(qpos=d.qpos + 1e-12 * jnp.tanh(_float_sum(out))), None
    return jax.lax.scan(body, data, None, length=steps)[0]
  return jax.jit(jax.vmap(one))


def stage_programs(env, steps: int) -> dict:
  """name -> jitted program; the prefixes in pipeline order, then the step and the proxy."""
  mx = env.mjx_model
  programs, prefix = {}, []
  for name, fns in STAGES:
    prefix = prefix + list(fns)

    def run(d, fns=tuple(prefix)):
      for f in fns:
        d = f(mx, d)
      return d
    programs[name] = _repeated(run, steps)
  programs["mjx.step"] = _repeated(lambda d: mjx.step(mx, d), steps)
  programs["tactile proxy"] = _repeated(env.tactile_sensors.sensordata, steps)
  return programs


def profile(env, start: mujoco.MjData, ctrl: np.ndarray, batch: int, steps: int) -> list[dict]:
  """Rows of stage, seconds per step of the whole batch, share of `mjx.step`."""
  one = mjx.put_data(env.mj_model, start).replace(ctrl=jnp.asarray(ctrl, jnp.float32))
  one = mjx.forward(env.mjx_model, one)
  data = jax.tree.map(lambda x: jnp.broadcast_to(x, (batch,) + x.shape), one)
  seconds = {}
  for name, fn in stage_programs(env, steps).items():
    seconds[name] = _timed(fn, data) / steps
  rows, before = [], 0.0
  for name, _ in STAGES:
    rows.append({"stage": name, "seconds": seconds[name] - before})
    before = seconds[name]
  rows.append({"stage": "sensor_acc, integration", "seconds": seconds["mjx.step"] - before})
  rows.append({"stage": "whole mjx.step", "seconds": seconds["mjx.step"]})
  rows.append({"stage": "tactile proxy (separate)", "seconds": seconds["tactile proxy"]})
  for row in rows:
    row["share"] = row["seconds"] / seconds["mjx.step"]
  return rows


def main(argv=None):
  parser = argparse.ArgumentParser(description=__doc__)
  parser.add_argument("--batch", type=int, default=16384)
  parser.add_argument("--steps", type=int, default=20)
  parser.add_argument("--start", default="inserting", choices=["grasped", "inserting"])
  parser.add_argument("--shape", default="cylinder")
  parser.add_argument("--layout", default="papillarray")
  args = parser.parse_args(argv)
  env = mjx_tactile.make("PegInsertion", **{"scene.peg_shape": args.shape,
                                            "scene.tactile_layout": args.layout})
  start, ctrl = start_states(env)[args.start]
  slots = mjx_internals.contact_slots(mjx.make_data(env.mjx_model))
  print(f"device {_device()} | scene {args.shape} {args.layout} | start {args.start} "
        f"({start.ncon} contacts in C) | B={args.batch} | mujoco {mujoco.__version__} "
        f"jax {jax.__version__} | {slots} MJX contact slots")
  t0 = time.perf_counter()
  rows = profile(env, start, ctrl, args.batch, args.steps)
  for row in rows:
    print(f"  {row['stage']:<36} {1e3 * row['seconds']:9.3f} ms per batch step  "
          f"{100 * row['share']:6.1f}%")
  print(f"(profile took {time.perf_counter() - t0:.0f} s with compiles)")


if __name__ == "__main__":
  main()
