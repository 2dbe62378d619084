"""Can the arms steer bi_push's bar along a sine? A scripted policy with the bar's true pose (a benchmark, not
a test), on evaluate's episodes (the paper's 20 tests, the path types in turn):

    python benchmarks/push_scripted.py                 # pure pursuit of the path point 60 mm ahead
    python benchmarks/push_scripted.py --turn-gain 0   # both sensors at one speed: the bar keeps its heading
    python benchmarks/push_scripted.py --proprio-only  # the bar's pose guessed from the TCPs, as a policy sees

Pure pursuit: the bar should head for the path point `--look-ahead` ahead of its centre; the sensor on the
outside of the turn pushes faster than the other by `--turn-gain` x the heading error (rad) x its share of
the sensors' spread, and each sensor turns to lie normal to the bar's back face.
"""
from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from bitouch_mjx.envs.bi_push import PATH_KINDS, path_y
from bitouch_mjx.envs.geometry import mean_angle, nearest_face_angle, unit, wrap_angle
from bitouch_mjx import envs
from bitouch_mjx.ppo import cli, resolve


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=1000, help="as evaluate's default")
    p.add_argument("--speed", type=float, default=0.8, help="forward action of both sensors (1: the speed limit)")
    p.add_argument("--turn-gain", type=float, default=8.0, help="speed difference (actions) per rad of heading error")
    p.add_argument("--yaw-gain", type=float, default=4.0, help="turn action per rad between a sensor and the bar")
    p.add_argument("--look-ahead", type=float, default=0.06, help="m along x from the bar's centre")
    p.add_argument("--proprio-only", action="store_true",
                   help="estimate the bar's pose from the measured TCPs, as the policy must (no tactile)")
    p.add_argument("--per-episode", action="store_true", help="print each episode's path and result")
    p.add_argument("--set", dest="settings", action="append", type=cli.key_value, default=[], metavar="KEY=VALUE")
    args = p.parse_args()
    if args.look_ahead <= 0:
        p.error("--look-ahead must be positive")
    try:
        overrides = resolve.resolve("bi_push", settings=args.settings, env_only=True).env_overrides
    except (cli.UsageError, resolve.ConfigError) as e:
        p.error(str(e))
    overrides = {"tactile_enabled": False, **overrides}
    env = envs.make("bi_push", **overrides)
    if env.config.impl == "warp":  # Warp's contact buffer is sized for the batch: one world per test
        env = envs.make("bi_push", worlds=env.eval_episodes, **overrides)
    c = env.config

    def policy(state):
        bar = env.object_poses(state.pipeline_state)[0]
        tcp = env.measured_tcp(state.pipeline_state)
        if args.proprio_only:  # the bar's back face lies along the sensors' tips, its centre half a depth ahead
            tyaw = mean_angle(tcp[:, 3])
            centre = tcp[:, :2].mean(0) + c.bar_size_m[0] / 2 * unit(tyaw)
            bar = jnp.array([centre[0], centre[1], 0.0, tyaw])
        ahead = bar[0] + args.look_ahead
        aim = path_y(ahead, state.info["path_kind"], state.info["path_param"], c.sine_period_m)
        heading = jnp.arctan2(aim - bar[1], args.look_ahead)
        yaw = nearest_face_angle(bar[3], heading, faces=2)
        error = wrap_angle(heading - yaw)
        side = (tcp[:, :2] - bar[:2]) @ jnp.array([-jnp.sin(yaw), jnp.cos(yaw)])  # + on the bar's left
        forward = args.speed - args.turn_gain * error * side / jnp.max(jnp.abs(side))
        turn = args.yaw_gain * wrap_angle(yaw - tcp[:, 3]) + 0.5 * args.turn_gain * error
        return jnp.clip(jnp.stack([forward, turn], -1).reshape(-1), -1.0, 1.0)

    n = env.eval_episodes
    reset, step = jax.jit(jax.vmap(env.eval_reset)), jax.jit(jax.vmap(lambda s: env.step(s, policy(s))))
    state = reset(jax.random.split(jax.random.PRNGKey(args.seed), n), jnp.arange(n))
    ended = np.zeros(n, bool)
    final = {k: np.zeros(n) for k in ("trajectory_error_mm", "goals_reached", "success")}
    for _ in range(c.episode_length):
        state = step(state)
        for k in final:  # an episode's metrics as they were at its end
            final[k] = np.where(ended, final[k], np.asarray(state.metrics[k]))
        ended |= np.asarray(state.done) > 0
    err, kind = final["trajectory_error_mm"], np.asarray(state.info["path_kind"])
    print(f"bi_push scripted (speed {args.speed}, turn gain {args.turn_gain}, look-ahead {args.look_ahead} m): "
          f"trajectory error {err.mean():.2f} ± {err.std():.2f} mm over {n} episodes, "
          f"whole path {final['success'].sum():.0f}/{n}, goals {final['goals_reached'].mean():.1f}")
    if args.per_episode:
        for i in range(n):
            print(f"  episode {i}: {list(PATH_KINDS)[kind[i]]} {float(state.info['path_param'][i]):+.3f}, "
                  f"{err[i]:.2f} mm, goals {final['goals_reached'][i]:.0f}")
    for name, k in (("linear", 0), ("sinusoidal", 1)):
        if (kind == k).any():
            print(f"  {name}: {err[kind == k].mean():.2f} ± {err[kind == k].std():.2f} mm, "
                  f"whole path {final['success'][kind == k].sum():.0f}/{(kind == k).sum()}")


if __name__ == "__main__":
    main()
