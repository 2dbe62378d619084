"""Deterministic evaluation episodes, their aggregation into the task's table row, and an optional video.

Protocol: N episodes in parallel (one env each, seeds from `seed`), the policy's mode as action, at most
episode_length steps; an episode ends at the env's first `done` or at episode_length. A task metric's
value for an episode is its value at the episode's last step (the envs keep task metrics as running
values: latched success, mean trajectory error so far, ...). Reported: mean ± std over the episodes.

Optional env hooks: `eval_metrics` (names of the table row; default: every metric), `eval_episodes`
(default N), `eval_reset(rng, episode_index)` (the paper's per-episode protocol, e.g. bi_gather's perturbation
counts in turn; default: reset(rng)), `eval_groups = (BY, METRIC)` (a second table: METRIC per value of the
metric BY, as the paper's Table III gives success per perturbation count), `eval_replaces = {KEY: EVAL_KEY}`
(config keys that evaluation reads from EVAL_KEY instead), `render(states) -> frames` for
the video (else MuJoCo's renderer through `to_mujoco(state) -> (MjModel, MjData)`).
"""
from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from bitouch_mjx.observation import TACTILE_KEY

UNSTABLE = "unstable"


@dataclasses.dataclass
class EpisodeResults:
    metrics: dict[str, np.ndarray]  # name -> (N,) final value per episode
    episode_reward: np.ndarray  # (N,) summed reward
    episode_length: np.ndarray  # (N,) steps
    trajectory: list[Any] | None = None  # episode 0's States (reset first), when recorded

    def summary(self) -> dict[str, dict[str, float]]:
        out = {name: _mean_std(v) for name, v in self.metrics.items()}
        out["episode_reward"] = _mean_std(self.episode_reward)
        out["episode_length"] = _mean_std(self.episode_length)
        return out

    @property
    def num_episodes(self) -> int:
        return int(self.episode_reward.shape[0])

    def unstable_note(self) -> str | None:
        """A line saying how many episodes an unstable physics step ended, if any did."""
        cut = int(np.sum(np.asarray(self.metrics.get(UNSTABLE, 0.0)) > 0))
        if not cut:
            return None
        return (f"{cut} of {self.num_episodes} episodes ended early on an unstable physics step; their metrics "
                "are their last stable step's")


def _mean_std(values: np.ndarray) -> dict[str, float]:
    values = np.asarray(values, dtype=np.float64)
    return {"mean": float(np.mean(values)), "std": float(np.std(values))}


def _world(state, i: int):
    """World i of a batched State. An mjx.Data pipeline_state is indexed by its own __getitem__, which leaves
    MuJoCo Warp's buffers shared by all worlds (contacts, nacon: no world axis) whole; for the JAX impl it is
    x[i] on every leaf, as for the rest of the State."""
    ps = state.pipeline_state
    out = jax.tree_util.tree_map(lambda x: x[i], state.replace(pipeline_state=None))
    return out.replace(pipeline_state=ps[i] if isinstance(ps, mjx.Data) else jax.tree_util.tree_map(
        lambda x: x[i], ps))


def eval_metric_names(env) -> tuple[str, ...]:
    """The metrics of the task's paper table row: env.eval_metrics, else every metric of the env."""
    names = env.eval_metrics
    if names:
        return tuple(names)
    state = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    return tuple(state.metrics.keys())


def headline_metric(env) -> str | None:
    """The metric training's progress bar shows: env.headline_metric, else the table row's first."""
    name = env.headline_metric
    if name:
        return name
    names = eval_metric_names(env)
    return names[0] if names else None


def _rollout(env, policy: Callable, keys: jax.Array, episode_length: int, metric_names: Sequence[str],
             record: bool):
    """Pure: N = len(keys) deterministic episodes; returns final metrics, rewards, lengths, env-0 states."""
    n = keys.shape[0]
    state = jax.vmap(env.eval_reset)(keys, jnp.arange(n))
    step = jax.vmap(env.step)
    # "unstable" (the envs' flag of a sanitised physics step) is always kept: such an episode was cut short.
    names = tuple(m for m in dict.fromkeys((*metric_names, UNSTABLE)) if m in state.metrics)
    first = _world(state, 0) if record else None

    def body(carry, t):
        state, active, finals, reward_sum, length, key = carry
        key, key_act = jax.random.split(key)
        action, _ = policy(state.obs, key_act)
        nstate = step(state, action)
        ends = jnp.logical_or(nstate.done > 0, t == episode_length - 1)
        write = jnp.logical_and(active, ends)
        finals = {m: jnp.where(write, jnp.asarray(nstate.metrics[m], jnp.float32), finals[m]) for m in names}
        reward_sum = reward_sum + jnp.where(active, nstate.reward, 0.0)
        length = length + active.astype(jnp.int32)
        active = jnp.logical_and(active, jnp.logical_not(ends))
        out = _world(nstate, 0) if record else None
        return (nstate, active, finals, reward_sum, length, key), out

    finals0 = {m: jnp.asarray(state.metrics[m], jnp.float32) for m in names}
    carry = (state, jnp.ones((n,), bool), finals0, jnp.zeros((n,), jnp.float32), jnp.zeros((n,), jnp.int32),
             jax.random.PRNGKey(0))
    (_, _, finals, reward_sum, length, _), traj = jax.lax.scan(body, carry, jnp.arange(episode_length))
    return finals, reward_sum, length, first, traj


class EpisodeRunner:
    """Compiles the rollout once; `run(policy_params_or_fn, seed)` as often as needed.

    make_policy: brax's make_policy(params, deterministic) (the rollout is compiled once, params are an
    argument), or None, in which case run() takes a policy function (compiled per function).
    """

    def __init__(self, env, num_episodes: int, episode_length: int, metric_names: Sequence[str] | None = None,
                 make_policy: Callable | None = None, record: bool = False):
        self.env = env
        self.num_episodes = int(num_episodes)
        self.episode_length = int(episode_length)
        self.metric_names = tuple(eval_metric_names(env) if metric_names is None else metric_names)
        self.record = record
        self.make_policy = make_policy
        self._compiled: dict[Any, Callable] = {}

    def _fn(self, key):
        if key not in self._compiled:
            if self.make_policy is not None:
                def fn(params, keys):
                    return _rollout(self.env, self.make_policy(params, deterministic=True), keys,
                                    self.episode_length, self.metric_names, self.record)
            else:
                policy = key

                def fn(_, keys):
                    return _rollout(self.env, policy, keys, self.episode_length, self.metric_names, self.record)
            self._compiled[key] = jax.jit(fn)
        return self._compiled[key]

    def run(self, policy_or_params, seed: int = 0) -> EpisodeResults:
        keys = jax.random.split(jax.random.PRNGKey(seed), self.num_episodes)
        if self.make_policy is not None:
            fn, arg = self._fn("params"), policy_or_params
        else:
            fn, arg = self._fn(policy_or_params), None
        finals, reward_sum, length, first, traj = jax.device_get(fn(arg, keys))
        trajectory = None
        if self.record:
            steps = int(length[0])
            trajectory = [first] + [jax.tree_util.tree_map(lambda x, i=i: x[i], traj) for i in range(steps)]
        return EpisodeResults(metrics={k: np.asarray(v) for k, v in finals.items()},
                              episode_reward=np.asarray(reward_sum), episode_length=np.asarray(length),
                              trajectory=trajectory)


# --- reporting --------------------------------------------------------------------------------------

def _fmt(stats: dict[str, float]) -> str:
    return f"{stats['mean']:.4g} ± {stats['std']:.3g}"


def markdown_table(task: str, results: EpisodeResults, metric_names: Sequence[str] | None = None) -> str:
    """The task's table row (paper Tables I-III style): one column per metric, mean ± std."""
    summary = results.summary()
    names = [m for m in (metric_names or results.metrics.keys()) if m in summary] + ["episode_reward",
                                                                                   "episode_length"]
    header = "| task | episodes | " + " | ".join(names) + " |"
    rule = "|" + "---|" * (len(names) + 2)
    row = f"| {task} | {results.num_episodes} | " + " | ".join(_fmt(summary[m]) for m in names) + " |"
    return "\n".join([header, rule, row])


def grouped(results: EpisodeResults, by: str, metric: str) -> dict[str, dict[str, float]]:
    """metric's mean ± std and episode count for each value of the metric `by`, in increasing order."""
    keys, values = np.asarray(results.metrics[by], np.float64), np.asarray(results.metrics[metric], np.float64)
    return {f"{k:g}": dict(_mean_std(values[keys == k]), n=int(np.sum(keys == k)))
            for k in np.unique(keys[np.isfinite(keys)])}


def group_table(task: str, results: EpisodeResults, by: str, metric: str) -> str:
    """One row: metric per value of `by` (a 0/1 metric as successes/episodes, else mean ± std)."""
    groups = grouped(results, by, metric)
    binary = bool(np.all(np.isin(results.metrics[metric], (0.0, 1.0))))
    cells = [f"{round(g['mean'] * g['n'])}/{g['n']}" if binary else f"{_fmt(g)} (n={g['n']})"
             for g in groups.values()]
    header = f"| {task}: {metric} by {by} | " + " | ".join(groups) + " |"
    return "\n".join([header, "|" + "---|" * (len(groups) + 1), f"| {results.num_episodes} episodes | "
                      + " | ".join(cells) + " |"])


def results_json(task: str, results: EpisodeResults, extra: dict[str, Any] | None = None,
                 groups: Sequence[str] | None = None) -> dict[str, Any]:
    """groups: (BY, METRIC) adds METRIC per value of BY under "groups"."""
    summary = results.summary()
    out = {
        "task": task,
        "episodes": results.num_episodes,
        "metrics": {k: dict(summary[k], values=np.asarray(v, np.float64).tolist())
                    for k, v in results.metrics.items()},
        "episode_reward": dict(summary["episode_reward"], values=results.episode_reward.astype(float).tolist()),
        "episode_length": dict(summary["episode_length"], values=results.episode_length.astype(int).tolist()),
    }
    if groups:
        by, metric = groups
        out["groups"] = {f"{metric}_by_{by}": grouped(results, by, metric)}
    return {**out, **(extra or {})}


# --- video ------------------------------------------------------------------------------------------

def _tactile_images(state) -> np.ndarray | None:
    if isinstance(state.obs, dict) and TACTILE_KEY in state.obs:
        return np.asarray(state.obs[TACTILE_KEY])
    return None


def scene_render_fn(env, height: int = 240, width: int = 320) -> Callable | None:
    """The env's own `render(states)`, else one built on MuJoCo's renderer from `env.to_mujoco(state)`
    (the Bi-Touch envs: both arms, the objects; camera from bitouch_mjx.render), else None."""
    if callable(getattr(env, "render", None)):
        return env.render
    if not callable(getattr(env, "to_mujoco", None)):
        return None

    def render(states):
        import mujoco  # MuJoCo picks its GL backend at import: set MUJOCO_GL=egl before (evaluate.py does)

        from bitouch_mjx.models.scene import scene_camera

        camera = scene_camera()
        model, _ = env.to_mujoco(states[0])
        frames = []
        with mujoco.Renderer(model, height=height, width=width) as renderer:
            for state in states:
                _, data = env.to_mujoco(state)
                renderer.update_scene(data, camera=camera)
                frames.append(renderer.render().copy())
        return frames

    return render


def compose_frames(trajectory: Sequence[Any], render: Callable | None, height: int = 240) -> list[np.ndarray]:
    """One RGB frame per state: the env's rendering (if any) with the two tactile images beside it."""
    import cv2

    scene = list(render(list(trajectory))) if render is not None else None
    frames = []
    for t, state in enumerate(trajectory):
        parts = []
        if scene is not None:
            img = np.asarray(scene[t])
            if img.dtype != np.uint8:
                img = np.clip(img * (255.0 if img.max() <= 1.0 else 1.0), 0, 255).astype(np.uint8)
            scale = height / img.shape[0]
            parts.append(cv2.resize(img[..., :3], (max(int(img.shape[1] * scale), 1), height),
                                    interpolation=cv2.INTER_AREA))
        tactile = _tactile_images(state)
        if tactile is not None:
            side = height // 2 if scene is not None else height
            imgs = []
            for img in tactile:
                img = np.clip(np.asarray(img, np.float32), 0.0, 1.0)
                img = cv2.resize((img * 255).astype(np.uint8), (side, side), interpolation=cv2.INTER_NEAREST)
                imgs.append(np.repeat(img[..., None], 3, axis=-1))
            column = np.concatenate(imgs, axis=0 if scene is not None else 1)
            if column.shape[0] < height:
                column = np.pad(column, ((0, height - column.shape[0]), (0, 0), (0, 0)))
            parts.append(column[:height])
        if not parts:
            raise ValueError("nothing to draw: the env has no render() and no tactile observation")
        frames.append(np.concatenate(parts, axis=1))
    return frames


def write_video(path: str | Path, frames: Sequence[np.ndarray], fps: float) -> Path:
    """Any format imageio writes: .mp4 through the ffmpeg that the imageio-ffmpeg wheel ships, .gif."""
    import imageio.v2 as imageio

    # imageio-ffmpeg starts ffmpeg with preexec_fn=os.setpgrp (so that Ctrl-C does not reach it), and a
    # preexec_fn makes Python run its fork handlers in the child between fork and exec: JAX's handler warns
    # "os.fork() was called ... will likely lead to a deadlock" on every video, and Python code in a child of
    # a threaded process is the deadlock risk itself. Without it the child is a plain fork+exec; the cost is
    # that a Ctrl-C during the write also stops ffmpeg, which the interrupted write would anyway.
    os.environ.setdefault("IMAGEIO_FFMPEG_NO_PREVENT_SIGINT", "1")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    frames = list(frames)
    try:
        if path.suffix.lower() == ".gif":
            imageio.mimsave(path, frames, duration=1000.0 / fps, loop=0)
        else:
            # macro_block_size=1: keep the frame size (ffmpeg's default rounds it up to a multiple of 16).
            imageio.mimsave(path, frames, fps=fps, macro_block_size=1)
    except (ValueError, RuntimeError, OSError) as e:
        raise RuntimeError(f"could not write {path}: {e}") from None
    return path


def save_json(path: str | Path, data: dict[str, Any]) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2, sort_keys=True))
    return path
