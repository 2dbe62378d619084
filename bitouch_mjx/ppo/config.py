"""PPO configurations per task and preset, as data.

    cfg = ppo_config("bi_reorient", preset="full")   # resolve.resolve applies flags and --set to it

Presets
- 'cpu' (default): small but real; finishes in under 10 minutes on a 2-core CPU (32 envs, 32² images).
- 'full': the GPU recipe, thousands of envs, sized for <= 5 minutes of wall clock per task on one H100.
- 'paper': the GPU recipe with the paper's own setup where it states one: 128² images and a critic that
  sees what the policy sees (no privileged vector), and the paper's reward terms alone (progress shaping off).

A preset sets the training recipe and the observation's image size, never the task: its `env` section
holds only image_size and privileged_critic (and, in 'paper', the observation the paper's policy had and its
reward terms: training choices that leave each task's ends and metrics as they are).
Task variants (action, drive, table contact, step size, episode length, reward shaping) are env keys,
given with --set. The CLI's --image-size/--image-mode and env keys given with --set are applied on top.
Original SB3 recipe for reference (docs/reference.md §5): 10 envs x 2048 steps per update, batch 64,
10 epochs, lr 3e-4, gamma 0.95, lambda 0.9, clip 0.2.
"""
from __future__ import annotations

import ast
import copy
import math
from typing import Any

import ml_collections

from bitouch_mjx.ppo import networks

PRESETS = ("cpu", "full", "paper")


def _base(preset: str) -> dict[str, Any]:
    common = dict(
        discounting=0.95,  # gamma per 0.1 s env step (original: 0.95)
        gae_lambda=0.9,  # original: 0.9
        clipping_epsilon=0.2,  # original: 0.2
        learning_rate=3e-4,  # original: 3e-4
        # > 0: brax's adaptive learning rate (divided by 1.5 when an SGD step's KL exceeds 2x this, multiplied
        # when under half, within 1e-5..1e-2); 0: fixed. The original's SB3 ends an update early at KL 0.15.
        desired_kl=0.0,
        entropy_cost=1e-3,
        max_grad_norm=1.0,
        reward_scaling=1.0,
        normalize_observations=True,  # running mean/std of proprio and privileged (never of tactile)
        num_resets_per_eval=0,  # brax: host-side resets of all envs per epoch (0: rely on auto-reset)
        seed=0,
        max_devices=0,  # 0: every local device; n: at most n (e.g. the 1-GPU half of a scaling test)
        log_training_metrics=True,  # episode metrics of the training rollouts to the bar and tensorboard
        num_eval_episodes=0,  # deterministic episodes run at each checkpoint (0: none)
        # Cut each env's first episode to a random length so that the envs do not reset in lockstep (an update
        # of the full preset sees 10 steps of every env; in lockstep all from one phase of the episode).
        # On in 'full', where it was measured; off in 'cpu', where it was not.
        stagger_episodes=False,
        max_minutes=0.0,  # wall-clock budget: stop at the last epoch's end that fits it (0: none)
    )
    if preset == "cpu":
        return dict(
            common,
            # Measured (2-core CPU, bi_reorient, 32² images): ~320 env steps/s after ~2.5 min of compiling,
            # so 81,920 steps finish in about 7 minutes.
            num_timesteps=81_920,
            num_envs=32,
            unroll_length=16,
            batch_size=64,  # trajectories of unroll_length per minibatch
            num_minibatches=4,  # 64 x 4 = 256 trajectories = 4096 env steps per update
            num_updates_per_batch=4,
            num_evals=6,  # checkpoints / progress epochs (brax: num_evals - 1 epochs)
            # 32² → 8² → 4² → 2² patches per sensor; 'patch' trains ~4x faster than 'conv' on a CPU.
            network=dict(networks.DEFAULT_NETWORK_CONFIG, tactile_encoder="patch", tactile_channels=(8, 16, 16),
                         tactile_kernel_sizes=(4, 2, 2), tactile_strides=(4, 2, 2), tactile_feature_size=32,
                         policy_hidden_sizes=(128, 128), value_hidden_sizes=(128, 128)),
            env=dict(image_size=32),
        )
    if preset in ("full", "paper"):
        full = dict(
            common,
            num_timesteps=20_000_000,
            num_envs=8192,
            # MuJoCo Playground's manipulation ratio: 256 x 32 = 8192 trajectories of 10 steps = 81,920 env
            # steps per update, 8 passes = 256 gradient steps. Against 20-step unrolls, 16 x 512, 4 passes
            # (1 gradient step per 2,560 env steps), at the same 3.5 minutes bi_push went 14.65 -> 10.8 mm
            # (H100, then H200); staggered, bi_reorient's seeds 1 and 2 reached 95 % training success at
            # 8.7 M and 7.3 M env steps with it, seed 1 not at 16 M without (H200).
            unroll_length=10,
            batch_size=256,
            num_minibatches=32,
            num_updates_per_batch=8,
            # bi_reorient in 4.6-4.8 min (H200), seed 0: 32/32 with it, 0/32 without; seeds 1 and
            # 2 with it and the ratio above: 32/32 each. bi_push 15/20 whole path in 2.8 min with it, 13/20
            # in 3.5 min without (docs/results.md).
            stagger_episodes=True,
            num_evals=21,  # ~1 M steps per epoch: fine enough for --max-minutes to stop close to its budget
            num_eval_episodes=0,
            learning_rate=5e-4,  # large batches take a larger step than the original's 3e-4
            entropy_cost=5e-3,
            # H200, 8192 envs, 128² (fake env, so network + PPO only): 'patch' 130 k env steps/s, 'conv' 56 k.
            network=dict(networks.DEFAULT_NETWORK_CONFIG, tactile_encoder="patch"),
            # 64², not the paper's 128²: at 128² PPO's rollout of 8192 envs asked an H100 for 93 GiB;
            # at 64² it trains there at ~81-99 k env steps/s after the first epoch.
            env=dict(image_size=64),
        )
        if preset == "full":
            return full
        # The paper's 128² images on a quarter of the envs (a quarter of the 93 GiB that 8192 asked for),
        # every env's trajectory in each update; its critic without the privileged vector (the paper's
        # PPO: Stable-Baselines3's shared observation); the paper's reward terms alone (no progress shaping).
        return dict(full, num_envs=2048, num_minibatches=8,
                    env=dict(image_size=128, privileged_critic=False, reward_config=dict(scales=dict(progress=0.0))))
    raise KeyError(preset)


# Per-task changes to the base preset (dotted keys): training only, never the task. bi_lift got 3x the
# samples in the original.
_TASK_OVERRIDES: dict[str, dict[str, dict[str, Any]]] = {
    "cpu": {},  # the 10-minute CPU budget, not the task, sets the size here
    "full": {
        "bi_lift": {"num_timesteps": 30_000_000},
        # A quarter of the envs: 4x the updates and the episodes per env for the same env steps. With the
        # paper's curriculum (--set gum_line=tcps --set gum_objects_episodes=2) on an H100, 4.8 min: 89/120
        # (22/30 on the paper's protocol), where 8,192 envs gave 68-71/120 (H200); on MuJoCo Warp, past
        # ~3.5 M env steps, its success fell; on Warp with entropy_cost=1e-3 it held: 26/30 and 102/120 in
        # 4.9 min, where on JAX 1e-3 is worse (docs/results.md).
        "bi_gather": {"num_envs": 2048, "num_minibatches": 8},
    },
    "paper": {
        "bi_lift": {"num_timesteps": 30_000_000},
        # The paper's bi_push policy observes its goal as it is, not also in the TCP pair's frame.
        "bi_push": {"env.goal_in_tcp_frame": False},
    },
}


def ppo_config(task: str, preset: str = "cpu") -> ml_collections.ConfigDict:
    """The PPO config for `task` under `preset` (a fresh ConfigDict each call)."""
    if preset not in PRESETS:
        raise KeyError(preset)
    cfg = ml_collections.ConfigDict(copy.deepcopy(_base(preset)))
    cfg.update_from_flattened_dict(_TASK_OVERRIDES.get(preset, {}).get(task, {}))
    return cfg


_BOOLEANS = {"1": True, "true": True, "yes": True, "on": True, "0": False, "false": False, "no": False, "off": False}


def parse_value(raw: str, current: Any) -> Any:
    """`raw` (a command-line string) as a value of the type of the field's `current` one; ml_collections checks
    the type when it is set. '1e6' is an integer; '0.8,1.2' (or '(0.8, 1.2)') a tuple typed as the current's."""
    text = raw.strip()
    if isinstance(current, ml_collections.ConfigDict):
        raise ValueError("a section, not a value: set its keys (dotted)")
    if isinstance(current, bool):
        if text.lower() not in _BOOLEANS:
            raise ValueError(f"expected a boolean, got {raw!r}")
        return _BOOLEANS[text.lower()]
    if isinstance(current, str):
        return text
    try:
        value = ast.literal_eval(text)
    except (ValueError, SyntaxError):
        value = text
    if isinstance(current, (tuple, list)):
        items = value if isinstance(value, (tuple, list)) else [s for s in text.strip("()[]").split(",") if s.strip()]
        return type(current)(parse_value(str(x), current[0]) if len(current) else x for x in items)
    if isinstance(current, int) and isinstance(value, float) and math.isfinite(value) and value == int(value):
        return int(value)  # 1e6
    if isinstance(current, float) and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if current is None and text.lower() in ("none", "null"):
        return None
    return value
