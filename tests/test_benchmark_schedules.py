"""
The benchmarks that call ``learn()`` more than once time (or measure) a run with the schedule of that run's K: a short
first ``learn()`` (to compile, or a first block) must not fix K for the whole run (``_fix_schedule`` takes K from
``total_steps``, else from the first ``learn()``; since the frame floor's cap at K / 100 a first ``learn(100)`` meant
frames of 8 steps).
"""

from __future__ import annotations

import importlib.util
import sys
import warnings
from pathlib import Path
from types import ModuleType

import pytest

from sb3_tripleqa import TripleQA

BENCHMARKS = Path(__file__).resolve().parent.parent / "benchmarks"


def _benchmark(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(f"_benchmark_{name}", BENCHMARKS / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


class _Recorded(TripleQA):
    """TripleQA that keeps the models built, so that a test can read the schedule a benchmark ran."""

    built: list[TripleQA] = []  # noqa: RUF012 (the test empties it)

    def __init__(self, *args, **kwargs) -> None:  # noqa: ANN002, ANN003
        super().__init__(*args, **kwargs)
        _Recorded.built.append(self)


@pytest.fixture
def recorded() -> list[TripleQA]:
    _Recorded.built = []
    return _Recorded.built


def test_fleet_speed_times_each_learner_with_the_schedule_of_the_timed_runs_steps(monkeypatch, recorded):
    fleet_speed = _benchmark("fleet_speed")
    monkeypatch.setattr(fleet_speed, "TripleQA", _Recorded)
    steps = 3_000
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a short run over its limit warns
        fleet_speed.learn_rate("next-move-local", 0, steps, "compiled")
    (model,) = recorded
    assert model.total_steps == steps  # not the compiling learn(100)'s K = 100
    assert model.frame_length == max(round(steps**0.45), min(6_400 // 8, steps // 100))  # 37 steps, not 8


def test_published_tasks_gives_tripleqa_the_schedule_of_the_whole_run_not_of_its_first_block(monkeypatch, recorded):
    published = _benchmark("published_tasks")
    monkeypatch.setitem(published.LEARNERS, "TripleQA", _Recorded)
    steps, block = 2_000, 500
    published.run_one("marsrover-4x4", "TripleQA", 0, steps, block, 0.2)
    (model,) = recorded
    assert model.num_timesteps == steps
    assert model.total_steps == steps  # not the first block's 500
