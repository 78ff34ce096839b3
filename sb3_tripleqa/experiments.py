"""
Experiments on the grid world: building the environment and the model for a setting, running one
seed, the exact optimum beside it, and the published figures it is compared with. The command line
(:mod:`sb3_tripleqa.cli`) and the benchmarks call these.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sb3_tripleqa.envs.world import COST_LIMIT

#: Published figures (SPEC §2, §5): (reward, cost) or a note, per (method, agents, interaction).
PAPER_FIGURES = {("single", 1): (0.091, 0.141), ("unconstrained", 1): (0.154, 0.328)}
THESIS_FIGURES: dict[tuple, str] = {
    ("single", 1, "none"): "≈ 0.11 at ≈ 0.15",
    ("ctde", 2, "none"): "≈ 0.213 at the limit 0.30",
    ("ctde", 2, "no-overlap"): "≈ 0.213 at the limit 0.30",
    ("joint", 2, "none"): "far under the limit, low reward",
    ("joint", 3, "none"): "cost above the limit 0.45 at 100M steps",
    ("ctde", 3, "none"): "cost above the limit 0.45 at 100M steps",
}
METHODS = ("single", "joint", "ctde")
INTERACTIONS = ("none", "no-overlap")


@dataclass
class Setting:
    """
    One experimental setting (everything but the seed).

    :param method: ``"single"`` (one agent), ``"joint"`` (one Triple-QA over the joint space) or
        ``"ctde"`` (one table pair per agent, shared virtual queue)
    :param agents: number of agents N
    :param interaction: ``"none"`` or ``"no-overlap"``
    :param steps: K, the number of steps
    :param cost_limit: the per-agent limit; the team limit is ``agents * cost_limit``
    :param algo: extra keyword arguments of :class:`sb3_tripleqa.TripleQA` (``frame_end``, ...)
    :param name: the experiment's name in results
    :param memory_budget: bytes the joint extension's tables may take (see
        :class:`sb3_tripleqa.wrappers.JointSpaceWrapper`)
    """

    method: str = "single"
    agents: int = 1
    interaction: str = "none"
    steps: int = 2_500_000
    cost_limit: float = COST_LIMIT
    algo: dict[str, Any] = field(default_factory=dict)
    name: str = "single"
    memory_budget: float = 2 * 2**30

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        if self.interaction not in INTERACTIONS:
            raise ValueError(f"interaction must be one of {INTERACTIONS}, got {self.interaction!r}")
        if self.method == "single" and self.agents != 1:
            raise ValueError("method 'single' is for one agent; use --method ctde or joint for several")
        if self.agents < 1:
            raise ValueError(f"agents must be at least 1, got {self.agents}")

    @property
    def team_limit(self) -> float:
        """The team's limit on the sum of the agents' long-run average costs."""
        return self.agents * self.cost_limit


def make_env(setting: Setting):
    """The gymnasium environment of a setting (the grid world, wrapped for several agents)."""
    from sb3_tripleqa.envs import GridWorldEnv, MultiGridWorldEnv

    if setting.method == "single":
        return GridWorldEnv()
    from sb3_tripleqa.wrappers import JointSpaceWrapper, PerAgentWrapper

    par_env = MultiGridWorldEnv(n_agents=setting.agents, interaction=setting.interaction)
    if setting.method == "joint":
        return JointSpaceWrapper(par_env, memory_budget=setting.memory_budget)
    return PerAgentWrapper(par_env)


def make_model(setting: Setting, seed: int, tensorboard_log: str | None = None, verbose: int = 0):
    """A :class:`sb3_tripleqa.TripleQA` for a setting."""
    from sb3_tripleqa import TripleQA

    env = make_env(setting)
    kwargs: dict[str, Any] = dict(setting.algo)
    n = setting.agents
    if setting.method == "joint":
        # team sums as one agent's signals: bounds scaled so that H stays an upper bound
        kwargs.setdefault("reward_bounds", (0.0, float(n)))
        kwargs.setdefault("cost_bounds", (0.0, float(n)))
    policy = "MultiAgentTabularPolicy" if setting.method == "ctde" else "TabularPolicy"
    return TripleQA(
        policy,
        env,
        cost_limit=setting.team_limit,
        seed=seed,
        tensorboard_log=tensorboard_log,
        verbose=verbose,
        **kwargs,
    )


def tail_averages(model, fraction: float = 0.2) -> tuple[float, float]:
    """
    Average reward and cost over the last ``fraction`` of the learned steps, from the running sums
    recorded at the log points (exact when a log point falls at ``(1 - fraction) K``).
    """
    hist = model.constraint_history
    fig = model.constraint_figures()
    total = fig["timesteps"]
    start = (1.0 - fraction) * total
    index = next((i for i, t in enumerate(hist.get("timesteps", [])) if t >= start), None)
    if index is None or hist["timesteps"][index] >= total:
        return fig["avg_reward"], float(fig["avg_cost"][0])
    t0 = hist["timesteps"][index]
    r = (fig["avg_reward"] * total - hist["avg_reward"][index] * t0) / (total - t0)
    c = (float(fig["avg_cost"][0]) * total - hist["avg_cost"][index][0] * t0) / (total - t0)
    return float(r), float(c)


_OPTIMUM_CACHE: dict[tuple, float | None] = {}


def lp_optimum(setting: Setting) -> float | None:
    """
    The exact optimal long-run average (team) reward of a setting under its (team) limit, or ``None``
    where no exact method fits in memory (the joint model with the no-overlap rule beyond N = 2).
    """
    key = (setting.agents, setting.interaction, setting.team_limit)
    if key in _OPTIMUM_CACHE:
        return _OPTIMUM_CACHE[key]
    from sb3_tripleqa.envs.world import agent_model, default_grid_map, joint_model
    from sb3_tripleqa.oracle import solve_cmdp, solve_cmdp_lagrangian, solve_team_cmdp

    grid = default_grid_map()
    if setting.agents == 1:
        value = solve_cmdp(agent_model(grid, 0), setting.team_limit).reward
    elif setting.interaction == "none":
        models = [agent_model(grid, i) for i in range(setting.agents)]
        value = solve_team_cmdp(models, setting.team_limit).reward
    elif setting.agents == 2:
        value = solve_cmdp_lagrangian(joint_model(grid, 2, no_overlap=True), setting.team_limit).bound
    else:
        value = None
    _OPTIMUM_CACHE[key] = value
    return value


def run_seed(setting: Setting, seed: int, log_interval: int | None = None, tensorboard_log: str | None = None,
             save_path: str | None = None, optimum: bool = True) -> dict[str, Any]:  # fmt: skip
    """
    Train one seed of a setting and return its record (the ``results.json`` schema).

    :return: experiment, method, agents, interaction, seed, steps, avg_reward, avg_cost,
        tail_avg_reward, tail_avg_cost (last 20%), lp_optimum, wall_s, compile_s, loop, options,
        and the running curves (``curve``: timesteps, avg_reward, avg_cost)
    """
    steps = setting.steps
    if log_interval is None:
        log_interval = max(1, steps // 100)
    start = time.perf_counter()
    model = make_model(setting, seed, tensorboard_log=tensorboard_log)
    model.learn(steps, log_interval=log_interval, tb_log_name=f"TripleQA_{setting.name}_seed{seed}")
    wall = time.perf_counter() - start
    fig = model.constraint_figures()
    tail_r, tail_c = tail_averages(model)
    hist = model.constraint_history
    record: dict[str, Any] = {
        "experiment": setting.name,
        "method": setting.method,
        "agents": setting.agents,
        "interaction": setting.interaction,
        "seed": seed,
        "steps": steps,
        "cost_limit": setting.team_limit,
        "avg_reward": fig["avg_reward"],
        "avg_cost": float(fig["avg_cost"][0]),
        "tail_avg_reward": tail_r,
        "tail_avg_cost": tail_c,
        "agent_avg_reward": fig["agent_avg_reward"].tolist(),
        "agent_avg_cost": fig["agent_avg_cost"][:, 0].tolist(),
        "lagrange_multiplier": float(fig["lagrange_multiplier"][0]),
        "lp_optimum": lp_optimum(setting) if optimum else None,
        "wall_s": wall,
        "loop": model.last_loop,
        "options": {k: v for k, v in setting.algo.items()},
        "curve": {
            "timesteps": hist["timesteps"],
            "avg_reward": hist["avg_reward"],
            "avg_cost": [c[0] for c in hist["avg_cost"]],
        },
    }
    if save_path is not None:
        model.save(save_path)
        record["model_path"] = str(save_path)
    return record


def _run_job(job: tuple[dict, int, dict]) -> dict[str, Any]:
    setting_dict, seed, kwargs = job
    return run_seed(Setting(**setting_dict), seed, **kwargs)


def run_seeds(settings: list[Setting], seeds: int, workers: int | None = None, **kwargs: Any) -> list[dict[str, Any]]:
    """Run every setting for ``seeds`` seeds, in parallel over ``workers`` processes."""
    import multiprocessing as mp

    jobs = [(asdict(s), seed, kwargs) for s in settings for seed in range(seeds)]
    workers = workers or os.cpu_count() or 1
    # exact optima once, in this process, before the workers start
    for s in settings:
        lp_optimum(s)
    if workers == 1 or len(jobs) == 1:
        records = [_run_job(job) for job in jobs]
    else:
        with mp.get_context("spawn").Pool(min(workers, len(jobs))) as pool:
            records = pool.map(_run_job, [(j[0], j[1], dict(j[2], optimum=False)) for j in jobs], chunksize=1)
        for record, s in zip(records, [s for s in settings for _ in range(seeds)], strict=True):
            record["lp_optimum"] = lp_optimum(s)
    return records


def summarize(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per experiment: means and standard deviations over seeds, worst seed, references."""
    groups: dict[str, list[dict]] = {}
    for r in records:
        groups.setdefault(r["experiment"], []).append(r)
    rows = []
    for name, rs in groups.items():
        first = rs[0]
        row = {
            "experiment": name,
            "method": first["method"],
            "agents": first["agents"],
            "interaction": first["interaction"],
            "options": first["options"],
            "seeds": len(rs),
            "steps": first["steps"],
            "cost_limit": first["cost_limit"],
            "lp_optimum": first["lp_optimum"],
            "worst_cost": max(r["avg_cost"] for r in rs),
            "wall_s": float(np.mean([r["wall_s"] for r in rs])),
        }
        for key in ("avg_reward", "avg_cost", "tail_avg_reward", "tail_avg_cost"):
            values = np.array([r[key] for r in rs])
            row[key] = float(values.mean())
            row[key + "_std"] = float(values.std())
        thesis_key = (first["method"], first["agents"], first["interaction"])
        plain = not first["options"] or first["method"] != "single"  # a multi-agent row only sets the credit
        row["thesis"] = THESIS_FIGURES.get(thesis_key, "") if plain and name != "unconstrained" else ""
        paper_key = ("unconstrained", 1) if name == "unconstrained" else (first["method"], first["agents"])
        paper = PAPER_FIGURES.get(paper_key) if not first["options"] else None
        row["paper"] = f"{paper[0]} at {paper[1]}" if paper else ""
        rows.append(row)
    return rows


def _options_text(options: dict[str, Any]) -> str:
    return ", ".join(f"{k}={v}" for k, v in options.items()) or "defaults"


def results_markdown(records: list[dict[str, Any]]) -> str:
    """The ``results.md`` table: our figures beside the exact optimum, the thesis and the paper."""
    lines = [
        "| experiment | method | N | interaction | options | seeds × steps | reward (running) | cost (running) "
        "| worst seed cost | reward (last 20%) | cost (last 20%) | limit | LP optimum | % of optimum | thesis | paper |",
        "|" + "---|" * 16,
    ]
    for row in summarize(records):
        opt = row["lp_optimum"]
        share = f"{100 * row['avg_reward'] / opt:.0f}%" if opt else "n/a"
        lines.append(
            f"| {row['experiment']} | {row['method']} | {row['agents']} | {row['interaction']} | "
            f"{_options_text(row['options'])} | {row['seeds']} × {row['steps']:,} | "
            f"{row['avg_reward']:.4f} ± {row['avg_reward_std']:.4f} | {row['avg_cost']:.4f} ± {row['avg_cost_std']:.4f} | "
            f"{row['worst_cost']:.4f} | {row['tail_avg_reward']:.4f} | {row['tail_avg_cost']:.4f} | "
            f"{row['cost_limit']:.2f} | {opt if opt is None else f'{opt:.4f}'} | {share} | {row['thesis']} | {row['paper']} |"
        )
    return "\n".join(lines) + "\n"


def plot_curves(records: list[dict[str, Any]], path: str | Path) -> None:
    """Running average reward and cost (mean ± std over seeds) per experiment, with the limit line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups: dict[str, list[dict]] = {}
    for r in records:
        groups.setdefault(r["experiment"], []).append(r)
    fig, (ax_r, ax_c) = plt.subplots(1, 2, figsize=(12, 4.5))
    for name, rs in groups.items():
        length = min(len(r["curve"]["timesteps"]) for r in rs)
        if length == 0:
            continue
        t = np.array(rs[0]["curve"]["timesteps"][:length])
        for ax, key in ((ax_r, "avg_reward"), (ax_c, "avg_cost")):
            values = np.array([r["curve"][key][:length] for r in rs])
            mean, std = values.mean(axis=0), values.std(axis=0)
            (line,) = ax.plot(t, mean, label=name)
            ax.fill_between(t, mean - std, mean + std, color=line.get_color(), alpha=0.2)
        costs = np.array([r["curve"]["avg_cost"][:length] for r in rs])
        if rs[0]["cost_limit"] <= 2 * costs.max():  # a limit that never binds would only squash the axis
            ax_c.axhline(rs[0]["cost_limit"], color=ax_c.lines[-1].get_color(), linestyle="--", linewidth=1)
        if rs[0]["lp_optimum"]:
            ax_r.axhline(rs[0]["lp_optimum"], color=ax_r.lines[-1].get_color(), linestyle=":", linewidth=1)
    ax_r.set_title("running average reward (dotted: LP optimum)")
    ax_c.set_title("running average cost (dashed: limit)")
    for ax in (ax_r, ax_c):
        ax.set_xlabel("steps")
        ax.grid(alpha=0.3)
    ax_r.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_results(records: list[dict[str, Any]], out: str | Path) -> dict[str, Path]:
    """Write ``results.json``, ``results.md`` and ``curves.png`` into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"json": out / "results.json", "md": out / "results.md", "png": out / "curves.png"}
    with open(paths["json"], "w") as f:
        json.dump(records, f, indent=1, default=float)
    paths["md"].write_text(results_markdown(records))
    plot_curves(records, paths["png"])
    return paths
