"""Physics throughput of the PegInsertion scene: MJX with and without the tactile proxy,
against C MuJoCo with its own tactile sensor on all CPU cores (`mujoco.rollout`).

  python -m bench.sim [--batches 1024 4096 16384] [--steps 50] [--c-batch 1024]
                     [--start grasped inserting]

Both engines step the same start states: the grasped peg above the hole, and the peg
pressed into the hole's wall mid-insertion.

Prints one line per figure with the device name; BENCHMARKS.md holds the results.
"""

import argparse
import copy
import os
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx
from mujoco import rollout as mj_rollout

import mjx_tactile


def _device() -> str:
  d = jax.devices()[0]
  return f"{d.platform}:{getattr(d, 'device_kind', d)}"


def _timed(fn, *args, repeats=3):
  out = fn(*args)
  jax.block_until_ready(out)   # compile
  out = fn(*args)
  jax.block_until_ready(out)   # mjx.step recompiles once on its own output
  best = np.inf
  for _ in range(repeats):
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    best = min(best, time.perf_counter() - t0)
  return best


def start_states(env) -> dict[str, tuple[mujoco.MjData, np.ndarray]]:
  """The states both engines step from, each with its constant control [nu]:

  - "grasped": the model's home pose, peg in the grasp above the hole, descending slowly
    (only the pads touch the handle);
  - "inserting": the peg 12 mm down the hole and pressed against its wall, as during an
    insertion (C MuJoCo then runs its narrow phase and its tactile sensor on every
    peg-hole contact too; MJX computes every candidate pair in either state).
  """
  m = env.mj_model
  grasped = mujoco.MjData(m)
  mujoco.mj_forward(m, grasped)
  grasped_ctrl = np.zeros(m.nu)
  grasped_ctrl[2] = -0.01
  inserting = mujoco.MjData(m)
  mujoco.mj_forward(m, inserting)
  inserting.mocap_pos[0] = 0.0           # the hole centred under the peg
  inserting.ctrl[:] = 0.0
  inserting.ctrl[2] = -0.022             # tip 12 mm below the hole's top face
  for _ in range(800):
    mujoco.mj_step(m, inserting)
  inserting.ctrl[0] = 0.002              # then push sideways, past the 0.5 mm clearance
  for _ in range(700):
    mujoco.mj_step(m, inserting)
  shaft = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "peg_shaft")
  contacts = inserting.contact.geom[:inserting.ncon]
  if not np.any(contacts == shaft):
    raise RuntimeError("bench.sim: the 'inserting' state has no peg-hole contact; the scene "
                       "or its controller changed, so this state no longer means what it says")
  return {"grasped": (grasped, grasped_ctrl), "inserting": (inserting, inserting.ctrl.copy())}


def mjx_programs(env, steps: int) -> dict:
  """Jitted `data [B] -> data [B]` of `steps` physics steps: physics only, and physics
  with the tactile proxy evaluated after every physics step (the env evaluates it once per
  policy step, so this is an upper bound on its cost). Built once, shared by every state."""
  mx, sensors = env.mjx_model, env.tactile_sensors

  def physics(data):
    def body(d, _):
      return mjx.step(mx, d), None
    return jax.lax.scan(body, data, None, length=steps)[0]

  def physics_tactile(data):
    def body(carry, _):
      d, acc = carry
      d = mjx.step(mx, d)
      return (d, acc + jnp.sum(sensors.sensordata(d))), None
    return jax.lax.scan(body, (data, 0.0), None, length=steps)[0]

  return {"physics_tactile": jax.jit(jax.vmap(physics_tactile)),
          "physics": jax.jit(jax.vmap(physics))}


def bench_mjx(env, programs: dict, start: mujoco.MjData, ctrl: np.ndarray, batch: int) -> dict:
  """Seconds per call of each program on `batch` copies of `start` driven by `ctrl`."""
  one = mjx.put_data(env.mj_model, start).replace(ctrl=jnp.asarray(ctrl, jnp.float32))
  data = jax.tree.map(lambda x: jnp.broadcast_to(x, (batch,) + x.shape), one)
  return {name: _timed(fn, data) for name, fn in programs.items()}


def bench_c(env, start: mujoco.MjData, ctrl_row: np.ndarray, batch: int, steps: int,
            nthread: int, sensors_on: bool) -> float:
  """Seconds for `batch` rollouts of `steps` steps from `start` on `nthread` threads."""
  m = env.mj_model
  if not sensors_on:
    m = copy.deepcopy(m)
    m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_SENSOR
  datas = [mujoco.MjData(m) for _ in range(nthread)]
  spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
  state = np.zeros(mujoco.mj_stateSize(m, spec))
  mujoco.mj_getState(m, start, state, spec)
  initial = np.tile(state, (batch, 1))
  ctrl = np.tile(ctrl_row, (batch, steps, 1))
  with mj_rollout.Rollout(nthread=nthread) as r:
    r.rollout(m, datas, initial, ctrl)  # warm-up
    t0 = time.perf_counter()
    r.rollout(m, datas, initial, ctrl)
    return time.perf_counter() - t0


def main(argv=None):
  parser = argparse.ArgumentParser(description=__doc__)
  parser.add_argument("--batches", type=int, nargs="+", default=[1024, 4096, 16384])
  parser.add_argument("--steps", type=int, default=50, help="physics steps per timing")
  parser.add_argument("--c-batch", type=int, default=1024, help="C MuJoCo rollouts")
  parser.add_argument("--shape", default="cylinder")
  parser.add_argument("--layout", default="papillarray")
  parser.add_argument("--proxy-cost", action=argparse.BooleanOptionalAction, default=True,
                      help="also time physics alone (one more compile per batch size)")
  parser.add_argument("--start", nargs="+", default=["grasped", "inserting"],
                      choices=["grasped", "inserting"], help="start states (see start_states)")
  args = parser.parse_args(argv)
  nthread = os.cpu_count()
  env = mjx_tactile.make("PegInsertion", **{"scene.peg_shape": args.shape,
                                            "scene.tactile_layout": args.layout})
  print(f"device {_device()} | scene {args.shape} {args.layout} | {nthread} CPU cores | "
        f"mujoco {mujoco.__version__} jax {jax.__version__}")
  states = start_states(env)
  programs = mjx_programs(env, args.steps)
  if not args.proxy_cost:
    del programs["physics"]
  for name in args.start:
    start, ctrl = states[name]
    t_c = bench_c(env, start, ctrl, args.c_batch, args.steps, nthread, sensors_on=True)
    t_c_off = bench_c(env, start, ctrl, args.c_batch, args.steps, nthread, sensors_on=False)
    c_rate = args.c_batch * args.steps / t_c
    print(f"[{name}, {start.ncon} contacts] C MuJoCo rollout, {nthread} threads, "
          f"B={args.c_batch}: {c_rate:,.0f} steps/s with its tactile sensor, "
          f"{args.c_batch * args.steps / t_c_off:,.0f} steps/s sensors off")
    for batch in args.batches:
      t = bench_mjx(env, programs, start, ctrl, batch)
      n = batch * args.steps
      versus_c = f"with tactile vs C all cores {n / t['physics_tactile'] / c_rate:.2f}x"
      if "physics" not in t:
        print(f"[{name}] MJX B={batch}: physics+tactile every step "
              f"{n / t['physics_tactile']:,.0f} steps/s | {versus_c}")
        continue
      share = t["physics_tactile"] / t["physics"] - 1.0
      print(f"[{name}] MJX B={batch}: physics {n / t['physics']:,.0f} steps/s | physics+tactile "
            f"every step {n / t['physics_tactile']:,.0f} steps/s | proxy cost {100 * share:+.1f}% "
            f"of a physics step | {versus_c}")


if __name__ == "__main__":
  main()
