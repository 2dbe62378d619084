"""Can bi_gather be solved in an episode? A scripted policy with the true state (a benchmark, not a test), on
evaluate's episodes (the same starts and perturbation schedule: the paper's 30 tests, 1-6 perturbations):
each sensor turns (at up to the yaw-rate limit) to push along the line from its cube to the other cube.

    python benchmarks/gather_scripted.py                       # the task's action: sideways speed and turn
    python benchmarks/gather_scripted.py --episodes 120        # more of evaluate's episodes
    python benchmarks/gather_scripted.py --action steer --proprio-only  # heads for the other TCP instead

`--action`: `paper` (default) is the task's own (the paper's: each sensor advances at 0.8 x 5 = 4 mm/s by
itself, the action is its sideways speed and turn, which close the sideways offset of the push point);
`steer` is the env's `action=forward` option (forward speed and turn, the sensor pushing at full speed);
`lateral` swaps in TCP-frame x, y and turn for this script only (speed at most the task's limit).
"""
from __future__ import annotations

import argparse
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from bitouch_mjx.envs.geometry import wrap_angle
from bitouch_mjx import envs
from bitouch_mjx.ppo import cli, resolve


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, help="default: the task's protocol (evaluate's episodes)")
    p.add_argument("--seed", type=int, default=1000, help="as evaluate's default")
    p.add_argument("--gain", type=float, default=0.5, help="share of the heading error turned in a step")
    p.add_argument("--action", choices=("paper", "steer", "lateral"), default="paper")
    p.add_argument("--proprio-only", action="store_true",
                   help="steer toward the other sensor's TCP, not the other cube (what a policy can see)")
    p.add_argument("--lateral-gain", type=float, default=0.5, help="share of the sideways offset closed in a step")
    p.add_argument("--set", dest="settings", action="append", type=cli.key_value, default=[], metavar="KEY=VALUE")
    args = p.parse_args()
    if args.episodes is not None and args.episodes < 1:
        p.error("--episodes must be positive")
    if args.proprio_only and args.action != "steer":
        p.error("--proprio-only steers: it goes with --action steer")
    try:
        overrides = resolve.resolve("bi_gather", settings=args.settings, env={"action": "forward"} if args.action == "steer" else {},
                                    env_only=True).env_overrides
    except (cli.UsageError, resolve.ConfigError) as e:
        p.error(str(e))
    overrides = {"tactile_enabled": False, **overrides}  # the script steers by the true state
    if args.episodes is None:
        args.episodes = envs.make("bi_gather", **{**overrides, "impl": "jax"}).eval_episodes
    env = envs.make("bi_gather", worlds=args.episodes, **overrides)
    if args.action == "lateral":
        env.controller.cfg = dataclasses.replace(env.controller.cfg, action_axes=("x", "y", "rz"), x_offset=0.0)
    elif (args.action == "paper") != (env.config.action == "lateral"):
        p.error(f"--action {args.action} does not go with the env's action={env.config.action}")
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
            return jnp.stack([forward, jnp.clip(side, -1.0, 1.0), rz], -1).reshape(args.episodes, -1)
        side = tcp_frame(sideways)[1]  # paper: the controller adds the forward speed
        return jnp.stack([jnp.clip(side, -1.0, 1.0), rz], -1).reshape(args.episodes, -1)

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
    c = env.config
    print(f"bi_gather scripted ({args.action}{', proprio only' if args.proprio_only else ''}; {args.episodes} of "
          f"evaluate's episodes from seed {args.seed}, {c.episode_length} steps): success {steps.size}/{args.episodes}",
          end="")
    print(f"; steps to success {steps.mean():.0f} (min {steps.min()}, max {steps.max()})" if steps.size else "")
    # Both sensors pushing straight close the gap by at most 2 x their forward speed x ctrl_dt_s a step: far
    # starts run out of time.
    forward = cfg.x_offset if args.action == "paper" else 1.0
    closing = 2 * forward * c.max_speed_mps * c.ctrl_dt_s * 1000
    reach = closing * c.episode_length + c.success_distance_m * 1000
    print(f"start distance {gap.mean():.0f} ± {gap.std():.0f} mm; the gap closes by at most {closing:.1f} mm a step, "
          f"so starts beyond {reach:.0f} mm (ε = {c.success_distance_m * 1000:.0f} mm) are out of reach: "
          f"{(gap > reach).sum()}/{args.episodes} here; by start distance:")
    for lo, hi in ((0, 200), (200, 250), (250, 300), (300, 330), (330, 350), (350, 500)):
        k = (gap >= lo) & (gap < hi)
        if k.any():
            print(f"  {lo}-{hi} mm: {(first[k] > 0).sum()}/{k.sum()}")
    counts = np.asarray(state.info["perturb_count"])
    print("by scheduled perturbations: " + ", ".join(
        f"{n}: {(first[counts == n] > 0).sum()}/{(counts == n).sum()}" for n in np.unique(counts)))


if __name__ == "__main__":
    main()
