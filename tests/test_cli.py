"""The ``sb3-tripleqa`` command line: train, solve and reproduce, on short runs."""

from __future__ import annotations

import importlib.metadata
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from sb3_tripleqa import TripleQA, experiments
from sb3_tripleqa.cli import _algo_kwargs, build_parser, main


def figure(text: str, pattern: str) -> float:
    match = re.search(pattern, text)
    assert match is not None, f"{pattern!r} not in\n{text}"
    return float(match.group(1))


def test_train_prints_the_learned_figures_beside_the_lp_optimum_and_saves_the_model(tmp_path, capsys):
    save = tmp_path / "model"
    code = main(["train", "--steps", "30000", "--log-dir", str(tmp_path / "tb"), "--save", str(save)])
    out = capsys.readouterr().out
    assert code == 0
    assert "loop: compiled" in out
    assert figure(out, r"exact LP optimum under the limit: ([0-9.]+)") == pytest.approx(0.1372, abs=5e-5)
    reward = figure(out, r"long-run average reward: ([0-9.]+)")
    cost = figure(out, r"cost: ([0-9.]+)\s+\(limit 0.15\)")
    # the printed figures are the saved model's
    model = TripleQA.load(save.with_suffix(".zip"))
    figures = model.constraint_figures()
    assert figures["timesteps"] == 30_000
    assert reward == pytest.approx(figures["avg_reward"], abs=5e-5)
    assert cost == pytest.approx(figures["avg_cost"][0], abs=5e-5)
    assert list((tmp_path / "tb").rglob("events.out.tfevents.*")), "no TensorBoard event file"


@pytest.mark.parametrize("frame_end", ["reset", "bonus", "none", "sync"])
def test_train_accepts_every_frame_end_mode(tmp_path, capsys, frame_end):
    save = tmp_path / "model"
    argv = ["train", "--steps", "3000", "--no-tensorboard", "--save", str(save), "--frame-end", frame_end]
    assert _algo_kwargs(build_parser().parse_args(argv))["frame_end"] == frame_end  # passed on, even the default
    assert main(argv) == 0
    assert TripleQA.load(save.with_suffix(".zip")).frame_end == frame_end
    assert "loop: compiled" in capsys.readouterr().out


def test_train_rejects_an_unknown_option_value(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["train", "--frame-end", "sometimes"])
    assert exit_info.value.code == 2
    assert "invalid choice" in capsys.readouterr().err


def test_train_ctde_prints_team_and_agent_figures(tmp_path, capsys):
    save = tmp_path / "model"
    code = main(["train", "--agents", "2", "--steps", "20000", "--no-tensorboard", "--save", str(save)])
    out = capsys.readouterr().out
    assert code == 0
    assert "ctde, 2 agent(s)" in out and "team cost limit 0.3" in out
    assert "loop: compiled" in out
    assert figure(out, r"exact LP optimum under the limit: ([0-9.]+)") == pytest.approx(0.2795, abs=5e-4)
    agents = [figure(out, rf"agent {i}: reward ([0-9.]+)") for i in range(2)]
    assert sum(agents) == pytest.approx(figure(out, r"long-run average reward \(team sums\): ([0-9.]+)"), abs=2e-4)


def test_solve_prints_the_exact_optimum_and_refuses_an_infeasible_limit(capsys):
    assert main(["solve", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["reward"] == pytest.approx(0.1372, abs=5e-5)
    assert result["cost"] == pytest.approx(0.15, abs=1e-6)
    assert result["unconstrained_reward"] == pytest.approx(0.1568, abs=5e-5)
    assert main(["solve", "--cost-limit", "0"]) == 2
    assert "infeasible" in capsys.readouterr().err


def test_reproduce_writes_json_markdown_and_curves(tmp_path, capsys):
    out_dir = tmp_path / "results"
    argv = ["reproduce", "single", "--seeds", "2", "--steps", "20000", "--workers", "1", "--out", str(out_dir)]
    assert main(argv) == 0
    records = json.loads((out_dir / "results.json").read_text())
    assert [r["seed"] for r in records] == [0, 1]
    assert all(r["steps"] == 20_000 for r in records)
    assert records[0]["avg_reward"] != records[1]["avg_reward"]  # two seeds, two runs
    assert "0.1372" in (out_dir / "results.md").read_text()
    assert (out_dir / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "wrote" in capsys.readouterr().out


def test_the_console_script_and_the_module_run_the_cli():
    (script,) = [e for e in importlib.metadata.entry_points(group="console_scripts") if e.name == "sb3-tripleqa"]
    assert script.load() is main
    commands = [[sys.executable, "-m", "sb3_tripleqa.cli"]]
    installed = Path(sys.executable).with_name("sb3-tripleqa")  # where pip puts the script of this environment
    if installed.exists():
        commands.append([str(installed)])
    for command in commands:
        done = subprocess.run([*command, "solve", "--json"], capture_output=True, text=True, check=True)
        assert json.loads(done.stdout)["reward"] == pytest.approx(0.1372, abs=5e-5)


def test_settings_and_runs_refuse_bad_sizes():
    for bad in (dict(steps=0), dict(agents=0, method="ctde"), dict(cost_limit=2.0), dict(memory_budget=float("nan"))):
        with pytest.raises(ValueError):
            experiments.Setting(**bad)
    with pytest.raises(ValueError, match="seeds must be a positive integer"):
        experiments.run_seeds([experiments.Setting(steps=10)], 0)


def test_results_are_replaced_together_or_not_at_all(tmp_path, monkeypatch):
    records = experiments.run_seeds([experiments.Setting(steps=20_000)], 1, workers=1)
    paths = experiments.write_results(records, tmp_path)
    before = {key: path.read_bytes() for key, path in paths.items()}

    def broken_plot(records, path):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(experiments, "plot_curves", broken_plot)
    with pytest.raises(OSError):
        experiments.write_results(records + records, tmp_path)
    assert {key: path.read_bytes() for key, path in paths.items()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["curves.png", "results.json", "results.md"]
