"""Training progress: brax's progress_fn feeding a tqdm bar (ETA, reward, headline metric), tensorboardX
scalars, a metrics.jsonl beside them and an optional user callback; and the max_minutes stop."""
from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

ProgressFn = Callable[[int, Mapping[str, float]], None]
METRICS_NAME = "metrics.jsonl"  # every logged scalar, one JSON object per line, in the run dir


class TimeLimitReached(Exception):
    """Raised at the end of the last epoch that fits max_minutes (its checkpoint is already written); caught
    by train(), which then finishes as usual. brax's loop has no stop hook, so an exception is the way out."""


class ProgressReporter:
    """brax progress_fn: feeds a tqdm bar, tensorboardX and an optional user callback.

    brax calls it (a) after each epoch with 'training/*' loss metrics and the env step count, and (b) with
    log_training_metrics, after each training step with 'episode/*' means of the episodes finished in the
    rollouts. Env steps/s are measured here: steps since the previous epoch / wall clock since then.
    """

    def __init__(self, total_steps: int, step_offset: int, logdir: Path | None, headline: str | None,
                 env_metrics: tuple[str, ...], final_metrics: tuple[str, ...], show_progress: bool,
                 user_fn: ProgressFn | None, time_limit_s: float = 0.0):
        self.total_steps = total_steps
        self.time_limit_s = time_limit_s
        self.step_offset = step_offset
        self.headline = headline
        self.env_metrics = set(env_metrics)
        self.final_metrics = set(final_metrics)
        self.user_fn = user_fn
        self.start_time = time.time()
        self.last_epoch_time = self.start_time
        self.last_epoch_step = 0
        self.first_epoch_end: tuple[float, int] | None = None
        self.epochs_done = 0
        self.last_epoch_s = 0.0  # wall clock of the last epoch (the first one includes compilation)
        self.last_scalars: dict[str, float] = {}
        self.position = 0
        self.bar = None
        self.writer = None
        if show_progress:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=total_steps, unit="step", unit_scale=True, dynamic_ncols=True,
                            desc="train", smoothing=0.3)
        if logdir is not None:
            from tensorboardX import SummaryWriter

            self.writer = SummaryWriter(str(logdir))
            self.metrics_path = logdir / METRICS_NAME

    def _write(self, global_step: int, scalars: Mapping[str, float]) -> None:
        if self.writer is None or not scalars:
            return
        for key, value in scalars.items():
            self.writer.add_scalar(key, float(value), global_step)
        self.writer.flush()
        # The same scalars as JSON lines, for notebooks and scripts that do not read tensorboard files.
        with open(self.metrics_path, "a") as f:
            f.write(json.dumps({"step": global_step, "time_s": round(time.time() - self.start_time, 3),
                                **{k: float(v) for k, v in scalars.items()}}) + "\n")

    def _advance(self, step: int) -> None:
        step = min(step, self.total_steps)
        if self.bar is not None and step > self.position:
            self.bar.update(step - self.position)
        self.position = max(self.position, step)

    def __call__(self, step: int, metrics: Mapping[str, Any]) -> None:
        epoch_end = any(k.startswith("training/") for k in metrics)
        try:
            self._report(int(step), metrics, epoch_end)
        except Exception as e:  # noqa: BLE001 - a logging failure must not kill (or hang) a training run
            print(f"warning: progress reporting failed: {e!r}")
        # Only at an epoch's end: brax calls this on the host then, after the epoch's checkpoint.
        if epoch_end and self.time_limit_s > 0 and 0 < step < self.total_steps and self.out_of_time():
            raise TimeLimitReached(step)

    def out_of_time(self) -> bool:
        """The budget is spent, or another epoch as long as the last would end past it. The first epoch's
        length is not a guide (it includes compilation), so after it only a spent budget stops the run."""
        next_epoch_s = self.last_epoch_s if self.epochs_done > 1 else 0.0
        return time.time() - self.start_time + next_epoch_s >= self.time_limit_s

    def _report(self, step: int, metrics: Mapping[str, Any], epoch_end: bool) -> None:
        now = time.time()
        scalars: dict[str, float] = {}
        length = float(np.mean(metrics.get("episode/length", 0.0)))
        for key, value in metrics.items():
            try:
                value = float(np.mean(np.asarray(value)))
            except (TypeError, ValueError):
                continue
            if key in ("training/sps", "episode/sps", "training/walltime"):
                continue  # brax's own rates: wrong with num_resets_per_eval > 1; ours are below
            if key.startswith("episode/"):
                name = key[len("episode/"):]
                if name in ("length", "sum_reward") or name in self.final_metrics:
                    pass  # final values of the episode (our episode wrapper), or brax's totals
                elif name in self.env_metrics:
                    if length <= 0:
                        continue
                    value = value / length  # brax sums per-step metrics: log the mean per step
                else:
                    key = "loss/" + name  # brax's logger mixes the training step's loss metrics in
            scalars[key] = value
        if epoch_end:
            dt = now - self.last_epoch_time
            if dt > 0 and step > self.last_epoch_step:
                scalars["perf/env_steps_per_s"] = (step - self.last_epoch_step) / dt
            scalars["perf/wall_clock_s"] = now - self.start_time
            scalars["perf/env_steps_per_s_overall"] = step / max(now - self.start_time, 1e-9)
            if self.first_epoch_end is None:
                self.first_epoch_end = (now, step)
            self.epochs_done += 1
            self.last_epoch_s = dt
            self.last_epoch_time, self.last_epoch_step = now, step
        global_step = self.step_offset + step
        self._write(global_step, scalars)
        self.last_scalars.update(scalars)
        self._advance(step)
        if self.bar is not None:
            postfix = {}
            if "episode/sum_reward" in self.last_scalars:
                postfix["reward"] = f"{self.last_scalars['episode/sum_reward']:.3g}"
            for prefix in ("eval/", "episode/"):
                if self.headline and prefix + self.headline in self.last_scalars:
                    postfix[self.headline] = f"{self.last_scalars[prefix + self.headline]:.3g}"
                    break
            if "perf/env_steps_per_s" in self.last_scalars:
                postfix["steps/s"] = f"{self.last_scalars['perf/env_steps_per_s']:.0f}"
            self.bar.set_postfix(postfix, refresh=True)
        if self.user_fn is not None:
            self.user_fn(global_step, scalars)

    def log_scalars(self, step: int, scalars: Mapping[str, float]) -> None:
        """Extra scalars (e.g. checkpoint evaluations) at this run's env step `step`."""
        self.last_scalars.update(scalars)
        self._write(self.step_offset + step, scalars)
        if self.user_fn is not None:
            self.user_fn(self.step_offset + step, dict(scalars))

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        if self.writer is not None:
            self.writer.close()
