"""Can bi_gather be solved in an episode? A scripted policy with the true state (a benchmark, not a test):
each sensor pushes at full speed and turns (at up to the yaw-rate limit) to head for the other cube.

    python benchmarks/gather_scripted.py --episodes 20 --gain 0.5 --set eval_perturbation_count=0,0
    python benchmarks/gather_scripted.py --episodes 30 --proprio-only  # heads for the other TCP instead

`--action` tries other action spaces than the task's (forward speed and turn, `steer`): `lateral` adds a
sideways speed (TCP-frame x, y and turn; speed at most the task's limit), which pushes along the line
between the cubes and closes the sideways offset of the push point; `paper` is the original code's (the
sensor advances at 4 mm/s by itself, the action is the sideways speed and the turn). Both only swap the
controller's action axes here, for this script.
"""
from __future__ import annotations

import argparse
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from bitouch_mjx.envs.geometry import wrap_angle
from bitouch_mjx.ppo import cli, driver, registry


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--seed", type=int, default=1000, help="as evaluate's default")
    p.add_argument("--gain", type=float, default=0.5, help="share of the heading error turned in a step")
    p.add_argument("--action", choices=("steer", "lateral", "paper"), default="steer")
    p.add_argument("--proprio-only", action="store_true",
                   help="steer toward the other sensor's TCP, not the other cube (what a policy can see)")
    p.add_argument("--lateral-gain", type=float, default=0.5, help="share of the sideways offset closed in a step")
    p.add_argument("--set", dest="settings", action="append", type=cli.key_value, default=[], metavar="KEY=VALUE")
    args = p.parse_args()
    if args.episodes < 1:
        p.error("--episodes must be positive")
    if args.proprio_only and args.action != "steer":
        p.error("--proprio-only steers: it goes with --action steer")
    try:
        overrides = cli.env_overrides("bi_gather", args.settings)
    except (cli.UsageError, driver.ConfigError) as e:
        p.error(str(e))
    env = registry.make("bi_gather", worlds=args.episodes, image_size=32, **overrides)
    if args.action != "steer":
        env.controller.cfg = dataclasses.replace(env.controller.cfg, action_axes=("x", "y", "rz"))
    cfg = env.controller.cfg
    yaw_step = cfg.max_yaw_rate_radps * cfg.ctrl_dt_s

    def policy(state):
        cubes = jax.vmap(env.object_poses)(state.pipeline_state)[:, :, :2]
        tcp = jax.vmap(env.measured_tcp)(state.pipeline_state)
        other = tcp[:, ::-1, :2] if args.proprio_only else cubes[:, ::-1]
        if args.action == "steer":
            heading = jnp.arctan2(other[..., 1] - tcp[..., 1], other[..., 0] - tcp[..., 0])
            rz = jnp.clip(args.gain * wrap_angle(heading - tcp[..., 3]) / yaw_step, -1.0, 1.0)
            return jnp.stack([jnp.ones_like(rz), rz], -1).reshape(args.episodes, -1)
        # Push along the line from the cube to the other cube, from a point just behind the cube on it.
        line = other - cubes
        u = line / jnp.maximum(jnp.linalg.norm(line, axis=-1, keepdims=True), 1e-6)
        rz = jnp.clip(args.gain * wrap_angle(jnp.arctan2(u[..., 1], u[..., 0]) - tcp[..., 3]) / yaw_step, -1.0, 1.0)
        behind = cubes - u * (state.info["object"].size[:, :, :1] + 0.003)
        offset = behind - tcp[..., :2]
        sideways = args.lateral_gain * (offset - jnp.sum(offset * u, -1, keepdims=True) * u) / cfg.ctrl_dt_s
        c, s = jnp.cos(tcp[..., 3]), jnp.sin(tcp[..., 3])

        def tcp_frame(v):  # task-frame (x, y) velocity → (forward, sideways) in units of the speed limit
            forward, side = c * v[..., 0] + s * v[..., 1], c * v[..., 1] - s * v[..., 0]
            return forward / cfg.max_speed_mps, side / cfg.max_speed_mps

        if args.action == "lateral":
            v = cfg.max_speed_mps * u + sideways
            speed = jnp.maximum(jnp.linalg.norm(v, axis=-1, keepdims=True), 1e-9)
            v = v * jnp.minimum(1.0, cfg.max_speed_mps / speed)
            forward, side = tcp_frame(v)
        else:  # paper: 4 mm/s forward by itself
            forward, side = jnp.full_like(rz, 0.004 / cfg.max_speed_mps), tcp_frame(sideways)[1]
        return jnp.stack([forward, jnp.clip(side, -1.0, 1.0), rz], -1).reshape(args.episodes, -1)

    # evaluate's episodes: the same starts, and the perturbation counts in turn (the paper's protocol)
    reset, step = jax.jit(jax.vmap(env.eval_reset)), jax.jit(jax.vmap(env.step))
    state = reset(jax.random.split(jax.random.PRNGKey(args.seed), args.episodes), jnp.arange(args.episodes))
    gap = np.asarray(state.info["gap_start"]) * 1000  # the cubes' start distance, mm
    first = np.full(args.episodes, -1)
    for t in range(env.config.episode_length):
        state = step(state, policy(state))
        hit = (np.asarray(state.metrics["success"]) > 0) & (first < 0)
        first[hit] = t + 1
    steps = first[first > 0]
    print(f"bi_gather scripted ({args.action}{', proprio only' if args.proprio_only else ''}): success {steps.size}/{args.episodes}", end="")
    print(f"; steps to success {steps.mean():.0f} (min {steps.min()}, max {steps.max()})" if steps.size else "")
    # Both sensors at full speed close the gap by at most 2 x max speed x ctrl_dt a step: far starts run out of time.
    closing = 2 * env.config.max_speed_mps * env.config.ctrl_dt * 1000
    print(f"by start distance (the gap closes by at most {closing:.1f} mm a step, ε = "
          f"{env.config.success_distance_m * 1000:.0f} mm):")
    for lo, hi in ((0, 200), (200, 250), (250, 300), (300, 350), (350, 500)):
        k = (gap >= lo) & (gap < hi)
        if k.any():
            print(f"  {lo}-{hi} mm: {(first[k] > 0).sum()}/{k.sum()}")
    counts = np.asarray(state.info["perturb_count"])
    print("by scheduled perturbations: " + ", ".join(
        f"{n}: {(first[counts == n] > 0).sum()}/{(counts == n).sum()}" for n in np.unique(counts)))


if __name__ == "__main__":
    main()
