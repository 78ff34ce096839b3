"""Callbacks for constrained, continuing tasks: long-run average reward and cost in SB3's logger."""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback


class ConstraintLoggerCallback(BaseCallback):
    """
    Log the long-run average reward and cost of any Stable-Baselines3 run on a continuing task.

    Every ``log_interval`` calls it records ``rollout/avg_reward`` and ``rollout/avg_cost`` (since the
    start of the run), ``rollout/window_avg_reward`` and ``rollout/window_avg_cost`` (since the previous
    record) and, for a :class:`sb3_tripleqa.TripleQA` model, ``train/virtual_queue`` and
    ``train/lagrange_multiplier``; then dumps the logger (off-policy algorithms only dump at episode
    ends, which a continuing task never reaches). The per-step cost is read from ``info[cost_key]``
    (the first entry when it is an array). For a TripleQA model the figures are the model's own,
    so the callback also works on the compiled learning loop, where it is called every
    ``log_interval`` steps.

    :param cost_key: the ``info`` key of the per-step cost
    :param log_interval: record (and dump) every this many calls (steps, with one environment)
    :param dump: whether to dump the logger after recording
    :param verbose: Verbosity level: 0 for no output, 1 for a line per record
    """

    def __init__(self, cost_key: str = "cost", log_interval: int = 10_000, dump: bool = True, verbose: int = 0):
        super().__init__(verbose)
        if log_interval < 1:
            raise ValueError(f"log_interval must be positive, got {log_interval}")
        self.cost_key = cost_key
        self.log_interval = log_interval
        self.dump = dump
        #: One dict per record: timesteps, avg_reward, avg_cost, window_avg_reward, window_avg_cost.
        self.history: list[dict[str, float]] = []
        self._sums = np.zeros(3)  # steps, reward, cost since the start
        self._window = np.zeros(3)

    @property
    def compiled_period(self) -> int:
        """The compiled learning loop calls :meth:`on_step` only every this many steps."""
        return self.log_interval

    def _on_training_start(self) -> None:
        self._sums[:] = 0.0
        self._window[:] = 0.0
        self._last = (0, 0.0, 0.0)

    def _accumulate(self) -> None:
        rewards = np.asarray(self.locals["rewards"], dtype=np.float64).reshape(-1)
        infos = self.locals["infos"]
        cost = 0.0
        for info in infos:
            if self.cost_key not in info:
                raise KeyError(
                    f"ConstraintLoggerCallback needs info['{self.cost_key}'], got keys {sorted(info)}; "
                    "see sb3_tripleqa.wrappers.SafetyGymnasiumAdapter for environments that return the cost from step()."
                )
            cost += float(np.asarray(info[self.cost_key], dtype=np.float64).reshape(-1)[0])
        step = np.array([len(rewards), rewards.sum(), cost])
        self._sums += step
        self._window += step

    def _on_step(self) -> bool:
        figures_of = getattr(self.model, "constraint_figures", None)
        if figures_of is None:
            self._accumulate()
        if self.n_calls % self.log_interval != 0:
            return True
        record: dict[str, Any] = {"timesteps": self.num_timesteps}
        if figures_of is not None:
            figures = figures_of()
            steps, reward, cost = figures["timesteps"], figures["avg_reward"], float(figures["avg_cost"][0])
            totals = (steps, reward * steps, cost * steps)
            last = self._last
            window = max(totals[0] - last[0], 1)
            record.update(
                avg_reward=reward,
                avg_cost=cost,
                window_avg_reward=(totals[1] - last[1]) / window,
                window_avg_cost=(totals[2] - last[2]) / window,
            )
            self._last = totals
            self.logger.record("train/virtual_queue", float(figures["virtual_queue"][0]))
            self.logger.record("train/lagrange_multiplier", float(figures["lagrange_multiplier"][0]))
        else:
            steps = max(self._sums[0], 1.0)
            window = max(self._window[0], 1.0)
            record.update(
                avg_reward=self._sums[1] / steps,
                avg_cost=self._sums[2] / steps,
                window_avg_reward=self._window[1] / window,
                window_avg_cost=self._window[2] / window,
            )
            self._window[:] = 0.0
        for key in ("avg_reward", "avg_cost", "window_avg_reward", "window_avg_cost"):
            self.logger.record(f"rollout/{key}", float(record[key]))
        self.history.append(record)
        if self.verbose >= 1:
            print(
                f"step {self.num_timesteps}: average reward {record['avg_reward']:.4f}, average cost {record['avg_cost']:.4f}"
            )
        if self.dump:
            self.logger.dump(step=self.num_timesteps)
        return True
