"""
The ``sb3-tripleqa`` command line: ``train``, ``reproduce``, ``solve``.

Examples::

    sb3-tripleqa train                                   # the grid world, 2.5M steps, seed 0
    sb3-tripleqa train --agents 3 --method ctde --credit local
    sb3-tripleqa reproduce single --seeds 5 --steps 2500000 --out results/single
    sb3-tripleqa solve --cost-limit 0.15
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

from sb3_tripleqa.core import FRAME_END_MODES
from sb3_tripleqa.envs.world import COST_LIMIT

# ----------------------------------------------------------------------------------------- experiments
#: The experiments of ``sb3-tripleqa reproduce NAME``: lists of (name, Setting keyword arguments).
#: Constants per frame-end treatment, each the best found by ``benchmarks/tune_defaults.py`` for it on
#: the grid world (every seed at or under the limit; see benchmarks/tune_*.txt). A full reset biases the
#: frame's utility estimate C̄ upwards (the tables restart at H), which a larger tightness ε offsets.
FRAME_MODE_CONSTANTS = {
    "reset": {"frame_end": "reset", "bonus_scale": 0.005, "tightness": 0.1},
    "bonus4": {"frame_end": "bonus", "frame_bonus": 4.0, "bonus_scale": 0.005, "tightness": 0.06},
    "bonus0.25": {"frame_end": "bonus", "frame_bonus": 0.25, "bonus_scale": 0.005, "tightness": 0.0},
    "none": {"frame_end": "none"},  # with the default bonus_scale 0.0125 and tightness 0.04
    "sync": {"frame_end": "sync"},  # the defaults
}


def _options_grid() -> list[tuple[str, dict]]:
    rows = []
    for acceptance in ("combined", "both"):
        for label, constants in FRAME_MODE_CONSTANTS.items():
            rows.append((f"{label}-{acceptance}", {"algo": dict(constants, acceptance=acceptance)}))
    # With a limit that never binds, Z stays 0 and Triple-QA is Optimistic Q-learning (Wei et al. 2020),
    # the paper's unconstrained baseline.
    rows.append(("unconstrained", {"cost_limit": 1.0}))
    return rows


def experiments(name: str, steps: int | None) -> list[tuple[str, dict]]:
    """The settings of a named experiment set."""
    k = steps
    if name == "single":
        return [("single", {"steps": k or 2_500_000})]
    if name == "options":
        return [(n, dict(kw, steps=k or 2_500_000)) for n, kw in _options_grid()]
    if name == "thesis":
        return [
            ("joint-2", {"method": "joint", "agents": 2, "steps": k or 2_500_000}),
            ("ctde-2-team", {"method": "ctde", "agents": 2, "steps": k or 2_500_000, "algo": {"credit": "team"}}),
            ("ctde-2-team-no-overlap", {"method": "ctde", "agents": 2, "interaction": "no-overlap",
                                        "steps": k or 2_500_000, "algo": {"credit": "team"}}),
            ("joint-3", {"method": "joint", "agents": 3, "steps": k or 100_000_000, "memory_budget": 4 * 2**30}),
            ("ctde-3-team", {"method": "ctde", "agents": 3, "steps": k or 100_000_000, "algo": {"credit": "team"}}),
        ]  # fmt: skip
    if name == "local":
        rows = [(f"ctde-{n}-local", {"method": "ctde", "agents": n, "steps": k or 25_000_000,
                                     "algo": {"credit": "local"}}) for n in (2, 3, 4, 5)]  # fmt: skip
        rows.append(("ctde-3-local-no-overlap", {"method": "ctde", "agents": 3, "interaction": "no-overlap",
                                                 "steps": k or 25_000_000, "algo": {"credit": "local"}}))  # fmt: skip
        return rows
    raise ValueError(f"unknown experiment {name!r}; choose from single, options, thesis, local")


EXPERIMENT_NAMES = ("single", "options", "thesis", "local")


# ----------------------------------------------------------------------------------------------- train
def _algo_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    kwargs: dict[str, Any] = {}
    for key in ("frame_end", "frame_bonus", "acceptance", "bonus_scale", "tightness", "exploration", "loop"):
        value = getattr(args, key, None)
        if value is not None:
            kwargs[key] = value
    if getattr(args, "method", "single") == "ctde":
        kwargs["credit"] = args.credit
    return kwargs


def cmd_train(args: argparse.Namespace) -> int:
    from sb3_tripleqa.experiments import Setting, lp_optimum, make_model, tail_averages

    method = args.method or ("single" if args.agents == 1 else "ctde")
    args.method = method
    setting = Setting(method=method, agents=args.agents, interaction=args.interaction, steps=args.steps,
                      cost_limit=args.cost_limit, algo=_algo_kwargs(args), name="train")  # fmt: skip
    log_dir = None if args.no_tensorboard else args.log_dir
    print(
        f"Triple-QA on the grid world: {method}, {args.agents} agent(s), interaction {args.interaction}, "
        f"{args.steps:,} steps, seed {args.seed}, team cost limit {setting.team_limit:g}"
    )
    start = time.perf_counter()
    model = make_model(setting, args.seed, tensorboard_log=log_dir, verbose=args.verbose)
    log_interval = max(1, args.steps // 100)
    model.learn(args.steps, log_interval=log_interval, tb_log_name=args.run_name, progress_bar=args.progress_bar)
    wall = time.perf_counter() - start
    figures = model.constraint_figures()
    tail_r, tail_c = tail_averages(model)
    optimum = lp_optimum(setting)
    save = Path(args.save)
    save.parent.mkdir(parents=True, exist_ok=True)
    model.save(save)
    team = " (team sums)" if args.agents > 1 else ""
    print(f"loop: {model.last_loop}" + (f" ({model.last_loop_reason})" if model.last_loop_reason else ""))
    print(f"long-run average reward{team}: {figures['avg_reward']:.4f}   cost: {figures['avg_cost'][0]:.4f}"
          f"   (limit {setting.team_limit:g})")  # fmt: skip
    print(f"last 20% of the steps:        reward {tail_r:.4f}   cost {tail_c:.4f}")
    if optimum is not None:
        print(f"exact LP optimum under the limit: {optimum:.4f}  (learned {100 * figures['avg_reward'] / optimum:.0f}%, "
              f"last 20% {100 * tail_r / optimum:.0f}%)")  # fmt: skip
    else:
        print("exact LP optimum: not computable here (joint model too large)")
    if args.agents > 1:
        for i, (r, c) in enumerate(zip(figures["agent_avg_reward"], figures["agent_avg_cost"][:, 0], strict=True)):
            print(f"  agent {i}: reward {r:.4f}  cost {c:.4f}")
    print(f"virtual queue Z: {figures['virtual_queue'][0]:.3f}   Z/eta (Lagrange multiplier): "
          f"{figures['lagrange_multiplier'][0]:.4f}")  # fmt: skip
    print(f"wall time: {wall:.2f} s (including compilation on a first run)")
    if log_dir is not None:
        print(f"TensorBoard logs: {Path(model.logger.dir).resolve()}   (tensorboard --logdir {log_dir})")
    print(f"saved model: {save.with_suffix('.zip').resolve()}")
    return 0


# ------------------------------------------------------------------------------------------- reproduce
def cmd_reproduce(args: argparse.Namespace) -> int:
    from sb3_tripleqa.experiments import Setting, results_markdown, run_seeds, write_results

    rows = experiments(args.experiment, args.steps)
    settings = [Setting(name=name, **kwargs) for name, kwargs in rows]
    if args.only:
        settings = [s for s in settings if s.name in args.only]
    print(f"reproduce {args.experiment}: {len(settings)} setting(s) × {args.seeds} seed(s), "
          f"{args.workers or os.cpu_count()} worker(s)", flush=True)  # fmt: skip
    start = time.perf_counter()
    records = run_seeds(settings, args.seeds, workers=args.workers)
    paths = write_results(records, args.out)
    print(results_markdown(records))
    print(f"wrote {paths['json']}, {paths['md']}, {paths['png']} in {time.perf_counter() - start:.1f} s")
    return 0


# ----------------------------------------------------------------------------------------------- solve
def cmd_solve(args: argparse.Namespace) -> int:
    from sb3_tripleqa.envs.world import agent_model, default_grid_map
    from sb3_tripleqa.oracle import InfeasibleCostLimitError, solve_cmdp, solve_team_cmdp

    grid = default_grid_map()
    limit = args.cost_limit * args.agents
    try:
        if args.agents == 1:
            solution = solve_cmdp(agent_model(grid, 0), limit)
            unconstrained = solve_cmdp(agent_model(grid, 0), None)
            result = {"reward": solution.reward, "cost": float(solution.costs[0]),
                      "lagrange_multiplier": float(solution.duals[0])}  # fmt: skip
        else:
            models = [agent_model(grid, i) for i in range(args.agents)]
            solution = solve_team_cmdp(models, limit)
            unconstrained = solve_team_cmdp(models, None)
            result = {"reward": solution.reward, "cost": float(solution.cost),
                      "lagrange_multiplier": float(solution.dual)}  # fmt: skip
    except InfeasibleCostLimitError as error:
        print(f"infeasible: {error}", file=sys.stderr)
        return 2
    result.update(agents=args.agents, cost_limit=limit, unconstrained_reward=unconstrained.reward)
    if args.json:
        print(json.dumps(result))
    else:
        who = "the grid world" if args.agents == 1 else f"{args.agents} agents without interaction (team sums)"
        print(f"exact optimum of {who} with long-run average cost <= {limit:g}:")
        print(f"  reward {result['reward']:.4f} at cost {result['cost']:.4f}; Lagrange multiplier "
              f"{result['lagrange_multiplier']:.4f}; unconstrained optimum {result['unconstrained_reward']:.4f}")  # fmt: skip
    return 0


# ------------------------------------------------------------------------------------------------ main
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sb3-tripleqa", description="Triple-QA for long-run average reward and cost.")
    sub = parser.add_subparsers(dest="command", required=True)

    def algo_options(p: argparse.ArgumentParser) -> None:
        p.add_argument("--frame-end", dest="frame_end", choices=tuple(FRAME_END_MODES), default=None)
        p.add_argument("--frame-bonus", dest="frame_bonus", type=float, default=None)
        p.add_argument("--acceptance", choices=("combined", "both"), default=None)
        p.add_argument("--bonus-scale", dest="bonus_scale", type=float, default=None, help="κ")
        p.add_argument("--tightness", type=float, default=None, help="ε")
        p.add_argument("--exploration", type=float, default=None)
        p.add_argument("--loop", choices=("auto", "compiled", "per-step"), default=None)

    train = sub.add_parser("train", help="train Triple-QA on the grid world and print its figures")
    train.add_argument("--steps", type=int, default=2_500_000)
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--agents", type=int, default=1)
    train.add_argument("--method", choices=("single", "joint", "ctde"), default=None,
                       help="default: single for one agent, ctde for several")  # fmt: skip
    train.add_argument("--credit", choices=("local", "team"), default="local")
    train.add_argument("--interaction", choices=("none", "no-overlap"), default="none")
    train.add_argument("--cost-limit", dest="cost_limit", type=float, default=COST_LIMIT, help="per agent")
    train.add_argument("--log-dir", dest="log_dir", default="runs/tensorboard")
    train.add_argument("--run-name", dest="run_name", default="TripleQA")
    train.add_argument("--no-tensorboard", dest="no_tensorboard", action="store_true")
    train.add_argument("--save", default="runs/tripleqa_grid")
    train.add_argument("--progress-bar", dest="progress_bar", action="store_true")
    train.add_argument("--verbose", type=int, default=0)
    algo_options(train)
    train.set_defaults(func=cmd_train)

    rep = sub.add_parser("reproduce", help="run an experiment set over seeds and write results")
    rep.add_argument("experiment", choices=EXPERIMENT_NAMES)
    rep.add_argument("--seeds", type=int, default=5)
    rep.add_argument("--steps", type=int, default=None, help="default: the experiment's own")
    rep.add_argument("--out", default="results")
    rep.add_argument("--workers", type=int, default=None, help="processes (default: one per core)")
    rep.add_argument("--only", nargs="*", default=None, help="run only these settings of the set")
    rep.set_defaults(func=cmd_reproduce)

    solve = sub.add_parser("solve", help="the exact LP optimum of the grid world")
    solve.add_argument("--cost-limit", dest="cost_limit", type=float, default=COST_LIMIT, help="per agent")
    solve.add_argument("--agents", type=int, default=1)
    solve.add_argument("--json", action="store_true")
    solve.set_defaults(func=cmd_solve)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``sb3-tripleqa`` console script."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
