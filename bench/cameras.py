"""Throughput of the ray-cast camera (`mjx_tactile.cameras`) on the PegInsertion scene, with
a camera added that looks down at the hole from 35 cm.

  python -m bench.cameras [--batch 64] [--width 32] [--height 24] [--repeats 5]

Prints the device, the compile time and rays/s of one jitted `render_batch` call (depth and
segmentation of B scenes).
"""

import argparse
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from mjx_tactile import cameras
from mjx_tactile.scenes import peg_insertion

_CAMERA = '<camera name="bench" pos="0 -.25 .25" xyaxes="1 0 0 0 .707 .707" fovy="45"/>'


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--batch", type=int, default=64)
  parser.add_argument("--width", type=int, default=32)
  parser.add_argument("--height", type=int, default=24)
  parser.add_argument("--repeats", type=int, default=5)
  args = parser.parse_args()

  xml = peg_insertion.build_xml(peg_insertion.default_config())
  model = mujoco.MjModel.from_xml_string(xml.replace("<worldbody>", "<worldbody>" + _CAMERA, 1))
  mj_data = mujoco.MjData(model)
  mujoco.mj_forward(model, mj_data)
  mx = mjx.put_model(model)
  batch = jax.tree.map(lambda x: jnp.broadcast_to(x, (args.batch, *x.shape)),
                       mjx.put_data(model, mj_data))
  cam = cameras.make_camera(model, "bench", args.width, args.height, max_depth=1.0)
  render = jax.jit(cameras.render_batch)

  t0 = time.perf_counter()
  jax.block_until_ready(render(cam, mx, batch))
  compile_s = time.perf_counter() - t0
  best = np.inf
  for _ in range(args.repeats):
    t0 = time.perf_counter()
    jax.block_until_ready(render(cam, mx, batch))
    best = min(best, time.perf_counter() - t0)
  device = jax.devices()[0]
  rays = args.batch * args.width * args.height
  print(f"device {device.platform}:{getattr(device, 'device_kind', device)}  "
        f"geoms {model.ngeom} (mesh faces {model.nmeshface})  B={args.batch} "
        f"{args.width}x{args.height}  compile {compile_s:.1f} s  call {best * 1e3:.1f} ms  "
        f"{rays / best:.3g} rays/s")


if __name__ == "__main__":
  main()
