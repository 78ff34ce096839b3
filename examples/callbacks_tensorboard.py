"""Callbacks and TensorBoard with TripleQA: checkpoints, evaluation, the constraint logger and a callback of your own.

SB3's ``CheckpointCallback`` and ``EvalCallback``, the package's ``ConstraintLoggerCallback`` and any callback with a
``compiled_period`` attribute run on the compiled loop at their period; any other callback makes ``learn()`` take the
per-step loop (and warn once). The TensorBoard keys written are printed at the end:

    python examples/callbacks_tensorboard.py --steps 1000000
    tensorboard --logdir runs/tensorboard
"""

import argparse
from pathlib import Path

import gymnasium as gym
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback, EvalCallback
from stable_baselines3.common.monitor import Monitor

import sb3_tripleqa  # noqa: F401  (registers "sb3_tripleqa/GridWorld-v0")
from sb3_tripleqa import ConstraintLoggerCallback, TripleQA


class QueueWatcher(BaseCallback):
    """A callback of your own: records the virtual queue every ``compiled_period`` steps, on either loop."""

    def __init__(self, every: int) -> None:
        super().__init__()
        self.compiled_period = every  # the compiled loop calls it every `every` steps
        self.every = every
        self.queue: list[float] = []

    def _on_step(self) -> bool:
        if self.n_calls % self.every == 0:  # on the per-step loop it is called at every step
            self.queue.append(float(self.model.policy.virtual_queue.numpy()[0]))
            self.logger.record("custom/virtual_queue", self.queue[-1])
        return True  # False stops learn()


def main(steps: int, out: str = "runs") -> dict:
    period = max(steps // 4, 1)
    model = TripleQA(
        "TabularPolicy", gym.make("sb3_tripleqa/GridWorld-v0"), seed=0, tensorboard_log=f"{out}/tensorboard"
    )
    callbacks = [
        CheckpointCallback(save_freq=period, save_path=f"{out}/checkpoints", name_prefix="tripleqa"),
        # episodes of 1,000 steps: SB3's evaluation reports the reward of the deterministic mode only
        EvalCallback(
            Monitor(gym.make("sb3_tripleqa/GridWorld-v0", max_episode_steps=1_000)), eval_freq=period, n_eval_episodes=2
        ),
        ConstraintLoggerCallback(log_interval=period),
        QueueWatcher(every=period),
    ]
    model.learn(total_timesteps=steps, callback=callbacks, tb_log_name="callbacks")
    print(
        f"loop: {model.last_loop}; checkpoints: {[p.name for p in sorted(Path(out, 'checkpoints').glob('*.zip'), key=lambda p: p.stat().st_mtime)]}"
    )
    print(f"virtual queue at each period: {[round(z, 3) for z in callbacks[3].queue]}")

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run = sorted(Path(out, "tensorboard").glob("callbacks_*"))[-1]
    events = EventAccumulator(str(run)).Reload()
    print(f"TensorBoard keys in {run}:")
    for key in sorted(events.Tags()["scalars"]):
        print(f"  {key}: {events.Scalars(key)[-1].value:.4f}")
    return {"model": model, "keys": events.Tags()["scalars"]}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1_000_000, help="training steps (default: %(default)s)")
    parser.add_argument("--out", default="runs", help="directory of the logs and checkpoints (default: %(default)s)")
    args = parser.parse_args()
    main(args.steps, args.out)
