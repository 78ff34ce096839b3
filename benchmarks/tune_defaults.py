"""
How the defaults of release 0.1 were chosen (see ``tune_robust.py`` for release 0.2's): a grid over the practical
constants on the paper's grid world (K = 2.5M steps, 5 seeds each), run on the compiled loop with release 0.1's
other settings (:data:`sb3_tripleqa.tripleqa.tripleqa.DEFAULTS_0_1`). The kept outputs ``tune_defaults_*.txt`` were printed
by release 0.1, whose learner drew its random stream from the environment's seed (fixed in 0.2): a rerun draws
other streams and does not reproduce them digit for digit.

For every setting it prints the mean running average reward and cost at the end over the seeds, the
worst seed's cost, and the tail (last 20%) averages. The default is the setting with the highest mean
reward among those whose every seed keeps the running average cost at or under the limit 0.15.

    python benchmarks/tune_defaults.py --out tune.json          # the first, coarse grid
    python benchmarks/tune_defaults.py --frames none --kappas 0.01,0.0125,0.015,0.02 --epsilons 0.02,0.04,0.06,0.08,0.1
    python benchmarks/tune_defaults.py --backend ray --address auto       # on a Ray cluster (sb3_tripleqa.sweep)
"""

from __future__ import annotations

import argparse
import itertools
import json

import numpy as np

from sb3_tripleqa.sweep import BACKENDS, run_jobs


def run(setting: dict) -> dict:
    from sb3_tripleqa import TripleQA
    from sb3_tripleqa.envs import GridWorldEnv
    from sb3_tripleqa.tripleqa.tripleqa import DEFAULTS_0_1

    kwargs = {k: v for k, v in setting.items() if k not in ("seed", "steps")}
    steps = setting["steps"]
    model = TripleQA(
        "TabularPolicy", GridWorldEnv(), cost_limit=0.15, seed=setting["seed"], **{**DEFAULTS_0_1, **kwargs}
    )
    model.learn(steps, log_interval=steps // 10)
    fig = model.constraint_figures()
    hist = model.constraint_history
    i80 = next(i for i, t in enumerate(hist["timesteps"]) if t >= 0.8 * steps)
    t80 = hist["timesteps"][i80]
    tail_r = (fig["avg_reward"] * steps - hist["avg_reward"][i80] * t80) / (steps - t80)
    tail_c = (fig["avg_cost"][0] * steps - hist["avg_cost"][i80][0] * t80) / (steps - t80)
    return dict(
        setting, avg_reward=fig["avg_reward"], avg_cost=float(fig["avg_cost"][0]), tail_reward=tail_r, tail_cost=tail_c
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=2_500_000)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--workers", type=int, default=None, help="processes (Ray: CPUs); default: one per core")
    parser.add_argument("--backend", choices=BACKENDS, default="local", help="local processes or Ray tasks")
    parser.add_argument("--address", default=None, help="--backend ray: the cluster's address (default: this machine)")
    parser.add_argument("--out", default=None, help="write every run as JSON")
    parser.add_argument(
        "--frames",
        default="none,reset,bonus:0.1,bonus:0.25,bonus:1,bonus:4",
        help="frame-end treatments, bonus:X for frame_end='bonus' with frame_bonus=X",
    )
    parser.add_argument("--kappas", default="0.005,0.0075,0.01,0.015,0.02,0.03", help="bonus scales κ")
    parser.add_argument("--epsilons", default="-0.04,-0.02,0,0.02", help="tightness values ε")
    args = parser.parse_args()
    frames = []
    for item in args.frames.split(","):
        kind, _, bonus = item.partition(":")
        frames.append({"frame_end": kind, "frame_bonus": float(bonus)} if bonus else {"frame_end": kind})
    kappas = [float(x) for x in args.kappas.split(",")]
    epsilons = [float(x) for x in args.epsilons.split(",")]
    grid = []
    for frame, kappa, eps in itertools.product(frames, kappas, epsilons):
        for seed in range(args.seeds):
            grid.append(dict(frame, bonus_scale=kappa, tightness=eps, seed=seed, steps=args.steps))
    runs = run_jobs(run, grid, backend=args.backend, workers=args.workers, address=args.address)
    if args.out:
        with open(args.out, "w") as f:
            json.dump(runs, f, indent=1)
    groups: dict[tuple, list] = {}
    for r in runs:
        key = (r["frame_end"], r.get("frame_bonus", ""), r["bonus_scale"], r["tightness"])
        groups.setdefault(key, []).append(r)
    rows = []
    for key, rs in groups.items():
        rows.append((*key, np.mean([r["avg_reward"] for r in rs]), np.mean([r["avg_cost"] for r in rs]),
                     max(r["avg_cost"] for r in rs), np.mean([r["tail_reward"] for r in rs]),
                     np.mean([r["tail_cost"] for r in rs])))  # fmt: skip
    rows.sort(key=lambda row: (row[6] > 0.15, -row[4]))
    print(
        f"{'frame_end':>9} {'bonus':>5} {'kappa':>6} {'eps':>6} | {'reward':>7} {'cost':>6} {'worst':>6} | {'tail r':>7} {'tail c':>6}"
    )
    for row in rows:
        print(
            f"{row[0]:>9} {row[1]!s:>5} {row[2]:>6} {row[3]:>6} | {row[4]:7.4f} {row[5]:6.4f} {row[6]:6.4f} | {row[7]:7.4f} {row[8]:6.4f}"
        )


if __name__ == "__main__":
    main()
