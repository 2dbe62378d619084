"""Tactile rendering throughput: images/s of TactileRenderer over batches of mjx.Data.

A script, not a test. It builds its own two-sensor scene (a box pressed 2 mm into both domes, a sphere
and a capsule against their sides),
so it does not depend on the task scenes. Compile time is excluded (one warm-up call first) and every
timed call ends in block_until_ready. One image = one sensor of one env, so a batch of N envs gives 2N.

  python benchmarks/bench_tactile.py --batch 16 64 256 --size 64 128 --mode depth markers
  python benchmarks/bench_tactile.py --batch 4096 16384 32768 --out bench.json      # on the GPU
"""
from __future__ import annotations

import argparse
import json
import platform
import re
import statistics
import time

import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx

from bitouch_mjx.tactile import TactileConfig, TactileRenderer

SCENE = """
<mujoco>
  <worldbody>
    <body name="arm1/tactip" mocap="true" pos="0 -0.2 0.1" euler="0 0 90">
      <body name="arm1/core">
        <joint name="arm1/core_x" type="slide" axis="1 0 0"/>
        <joint name="arm1/core_y" type="slide" axis="0 1 0"/>
        <joint name="arm1/core_z" type="slide" axis="0 0 1"/>
        <geom type="sphere" size="0.02" contype="0" conaffinity="0"/>
      </body>
    </body>
    <body name="arm2/tactip" mocap="true" pos="0 0.2 0.1" euler="0 0 -90">
      <body name="arm2/core">
        <joint name="arm2/core_x" type="slide" axis="1 0 0"/>
        <joint name="arm2/core_y" type="slide" axis="0 1 0"/>
        <joint name="arm2/core_z" type="slide" axis="0 0 1"/>
        <geom type="sphere" size="0.02" contype="0" conaffinity="0"/>
      </body>
    </body>
    <body name="objects" mocap="true">
      <geom name="box" type="box" size="0.05 0.182 0.05" pos="0 0 0.1"/>
      <geom name="ball" type="sphere" size="0.015" pos="0.03 -0.19 0.1"/>
      <geom name="rod" type="capsule" size="0.008 0.04" pos="-0.03 0.19 0.1"/>
    </body>
  </worldbody>
</mujoco>"""


def batched_data(model, batch: int, rng):
    """N copies of one mjx.Data with every object geom jittered by up to ±5 mm, so images differ."""
    mujoco_data = mujoco.MjData(model)
    mujoco.mj_forward(model, mujoco_data)
    data = mjx.put_data(model, mujoco_data)
    data = jax.tree.map(lambda x: jnp.broadcast_to(x, (batch,) + x.shape), data)
    jitter = jax.random.uniform(rng, (batch,) + data.geom_xpos.shape[1:], minval=-0.005, maxval=0.005)
    return data.replace(geom_xpos=data.geom_xpos + jitter)


def time_render(model, mode: str, size: int, batch: int, repeats: int, geoms) -> dict:
    cfg = TactileConfig(image_mode=mode, image_size=size)
    renderer = TactileRenderer(model, object_geoms=geoms, config=cfg)
    data = jax.block_until_ready(batched_data(model, batch, jax.random.PRNGKey(batch)))
    t0 = time.perf_counter()
    render = jax.jit(jax.vmap(renderer)).lower(data).compile()
    out = jax.block_until_ready(render(data))  # compile + first run, not timed
    compile_s = time.perf_counter() - t0
    assert out.shape == (batch, 2, size, size)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(render(data))
        times.append(time.perf_counter() - t0)
    best, median = min(times), statistics.median(times)
    images = 2 * batch
    return dict(mode=mode, size=size, batch_envs=batch, images_per_call=images, geoms=list(geoms),
                best_ms=1e3 * best, median_ms=1e3 * median, images_per_s=images / median,
                best_images_per_s=images / best, compile_s=compile_s,
                image_kernels=image_kernels(render.as_text(), size))


def image_kernels(hlo: str, size: int) -> int:
    """How many top-level kernels of the compiled program write an image-sized array: 1 means the whole
    render fused into one kernel with no image-sized intermediate in device memory."""
    entry = hlo[hlo.index("ENTRY"):]
    shape = re.compile(rf"\[[0-9,]*{size},{size}\]")
    return sum(1 for line in entry.splitlines()
               if "=" in line and shape.search(line.split("=", 1)[1].split("(", 1)[0])
               and any(op in line for op in (" fusion(", " custom-call(", " dot(")))


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch", type=int, nargs="+", default=[16, 64, 256], help="envs per call")
    p.add_argument("--size", type=int, nargs="+", default=[64, 128], help="image sizes (square)")
    p.add_argument("--mode", nargs="+", default=["depth", "markers"],
                   choices=["depth", "markers", "indentation"])
    p.add_argument("--geoms", nargs="+", default=["box", "ball", "rod"], help="object geoms ray-cast")
    p.add_argument("--repeats", type=int, default=10, help="timed calls per setting")
    p.add_argument("--out", help="write the results as JSON here")
    args = p.parse_args()

    model = mujoco.MjModel.from_xml_string(SCENE)
    device = jax.devices()[0]
    rows = []
    print(f"device: {device.device_kind} ({device.platform}), jax {jax.__version__}, geoms {args.geoms}")
    print(f"{'mode':<12}{'size':>6}{'envs':>8}{'images':>9}{'median ms':>11}{'images/s':>14}{'compile s':>11}"
          f"{'kernels':>9}")
    for mode in args.mode:
        for size in args.size:
            for batch in args.batch:
                r = time_render(model, mode, size, batch, args.repeats, args.geoms)
                rows.append(r)
                print(f"{mode:<12}{size:>6}{batch:>8}{r['images_per_call']:>9}{r['median_ms']:>11.3f}"
                      f"{r['images_per_s']:>14,.0f}{r['compile_s']:>11.2f}{r['image_kernels']:>9}",
                      flush=True)
    if args.out:
        meta = dict(device=device.device_kind, platform=device.platform, jax=jax.__version__,
                    python=platform.python_version(), date=time.strftime("%Y-%m-%d %H:%M:%S"))
        with open(args.out, "w") as f:
            json.dump(dict(meta=meta, results=rows), f, indent=2)


if __name__ == "__main__":
    main()
