"""What one 10 Hz control step costs on the robot's PC, piece by piece (a benchmark: prints numbers).

    python benchmarks/deploy_step.py [--policy policies/bi_reorient] [--gan-size 128]

The arm conversions are timed both as JAX called eagerly (as an uncompiled bridge would run them)
and compiled (as ArmBridge runs them), on the same inputs; the policy is the exported numpy actor; the GAN is an
untrained generator of the default (docs/reference.md §6) size on two images, which costs what a trained one does.
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np


def per_call_ms(fn, n=50) -> float:
    jax.block_until_ready(fn())
    start = time.perf_counter()
    for _ in range(n):
        out = fn()
    jax.block_until_ready(out)
    return (time.perf_counter() - start) / n * 1e3


def main():
    p = argparse.ArgumentParser()
    # The repository's shipped policy, beside this folder (policies are not package data)
    p.add_argument("--policy", type=Path, default=Path(__file__).resolve().parents[1] / "policies" / "bi_reorient")
    p.add_argument("--gan-size", type=int, default=128)
    args = p.parse_args()
    from bitouch_mjx.deploy import arms, export, gan, goals
    from bitouch_mjx.models import mg400
    from bitouch_mjx import envs
    from bitouch_mjx.observation import TACTILE_KEY
    from bitouch_mjx.ppo import cli

    cli.use_compilation_cache()
    out = Path(tempfile.mkdtemp()) / "policy.npz"
    _, policy = export.export(args.policy, out)
    env = envs.make(policy.task, worlds=1, **policy.config["env_overrides"])
    bridge = arms.ArmBridge(env)
    c = bridge.controller
    target = jnp.asarray(env.rest_tcp)
    poses = bridge.dobot_poses(target)
    action = jnp.zeros(env.action_size)
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}; policy {policy.task} at {env.config.image_size}²")

    def eager_tcp_world():
        pose = c.to_world(mg400.flange_to_tcp(arms.dobot_to_flange(poses)))
        mid = (c.low[:, 3] + c.high[:, 3]) / 2
        return pose.at[:, 3].set(mid + mg400.wrap_angle(pose[:, 3] - mid))

    rows = [("tcp_world", eager_tcp_world, lambda: bridge.tcp_world(poses)),
            ("integrate", lambda: c.integrate(target, action), lambda: bridge.integrate(target, action)),
            ("dobot_poses", lambda: arms.flange_to_dobot(mg400.tcp_to_flange(c.to_mount(target))),
             lambda: bridge.dobot_poses(target))]
    total = [0.0, 0.0]
    for name, eager, compiled in rows:
        e, j = per_call_ms(eager), per_call_ms(compiled)
        total[0] += e
        total[1] += j
        print(f"{name:12s} eager {e:7.2f} ms   compiled {j:6.3f} ms")
    print(f"{'arms, all':12s} eager {total[0]:7.2f} ms   compiled {total[1]:6.3f} ms")
    tcp = bridge.tcp_task(poses)
    goal = {"bi_reorient": dict(goal_angle=1.0), "bi_push": dict(path=("linear", 0.1))}.get(policy.task, {})
    tracker = goals.start(env, tcp, **goal)
    print(f"goal observation    {per_call_ms(lambda: tracker.observation(target)):6.3f} ms")
    obs = {"proprio": np.zeros(policy.proprio_size, np.float32),
           TACTILE_KEY: np.zeros(policy.tactile_shape, np.float32)}
    print(f"numpy policy        {per_call_ms(lambda: policy(obs)):6.3f} ms")
    config = gan.GanConfig(image_size=args.gan_size)
    params = gan.init(config, jax.random.PRNGKey(0)).generator_params
    images = jnp.zeros((2, args.gan_size, args.gan_size))
    print(f"GAN, 2 × {args.gan_size}²       {per_call_ms(lambda: gan.translate(params, config, images), n=10):6.2f} ms")
    print(f"overhead ArUco, 1280×720, 6 markers {per_call_ms(aruco_step(), n=20):6.2f} ms")


def aruco_step():
    """deploy.aruco's per-step work: detect in a 1280 × 720 frame holding six 40-px markers, solve two."""
    import cv2

    from bitouch_mjx.deploy import aruco

    frame = np.full((720, 1280), 110, np.uint8)
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    for i in range(6):
        x, y = 150 + 180 * i, 300 + 60 * (i % 2)
        frame[y - 15:y + 55, x - 15:x + 55] = 255
        frame[y:y + 40, x:x + 40] = cv2.aruco.generateImageMarker(dictionary, i, 40, borderBits=1)
    marker = aruco.ObjectMarker(0, 0.03)
    config = aruco.TrackerConfig(camera_matrix=[[900, 0, 640], [0, 900, 360], [0, 0, 1]], dist_coeffs=[],
                                 table_markers={3: (0.0, 0.0, 0.0), 4: (0.2, 0.0, 0.0), 5: (0.0, 0.2, 0.0)},
                                 table_marker_size_m=0.04, objects=(marker,))
    detect = aruco.Detector(config.dictionary)

    def step():
        seen = detect(frame)
        return [aruco.object_pose(seen[i], marker, np.eye(4), config) for i in (0, 1)]

    return step


if __name__ == "__main__":
    main()
