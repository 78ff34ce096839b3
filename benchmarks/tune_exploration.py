"""
Exploration that finds far rewards: the study that chose Triple-QA's exploration bonus (``bonus_scale``, and
``bonus_target``, where the bonus goes) on the tune part of the benchmark suite, with its hard-exploration
families (RiverSwim chains of 12-20 states and three cost layouts, FrozenLake 6x6, a deterministic maze with a
distractor reward).

Each candidate runs the split (:func:`sb3_tripleqa.lab.benchmark.run_suite`: the defaults plus the candidate's
options) and prints one row per case (mean running reward / LP, the worst seed's running cost minus the limit, the
same two for the policy handed back) and a line per candidate: the cases that pass (every seed within +0.005 of the
limit and the mean reward at least 90% of the LP optimum, as ``sb3-tripleqa benchmark``), on the running averages
and deployed, and the mean and least R/LP. The rule of the choice: the most tune cases passing on the running
averages, then the most passing deployed, then the highest mean R/LP. The choice is then reported on the held-out
part with ``sb3-tripleqa benchmark --split heldout`` (it never enters this study):

    python benchmarks/tune_exploration.py --split tune [--seeds 2] [--steps 5000000] [--skip grid]

``benchmarks/tune_exploration.txt`` is the printed output (the command is its first line). A candidate is a
JSON object of ``TripleQA`` options; the default list is below (``{"bonus_scale": 0}``: release 0.2.0's defaults).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from sb3_tripleqa.lab.benchmark import run_suite, summarize
from sb3_tripleqa.lab.suite import SPLITS, suite_cases

#: The candidates of the study: no bonus (release 0.2.0), the paper's bonus in both targets at release 0.1's κ, and
#: the bonus in the reward target alone at three scales.
CANDIDATES = (
    {"bonus_scale": 0.0},
    {"bonus_scale": 0.0125, "bonus_target": "both"},
    {"bonus_scale": 0.004, "bonus_target": "reward"},
    {"bonus_scale": 0.006, "bonus_target": "reward"},
    {"bonus_scale": 0.008, "bonus_target": "reward"},
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--split", choices=SPLITS, default="tune")
    parser.add_argument("--candidates", nargs="+", default=None, help="JSON objects of TripleQA options")
    parser.add_argument("--steps", type=int, default=5_000_000)
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--skip", nargs="*", default=[], help="cases left out (e.g. grid: a Python world, slow)")
    parser.add_argument("--workers", type=int, default=None)
    args = parser.parse_args()
    cases = [c for c in suite_cases(args.split) if c.name not in set(args.skip)]
    candidates = [json.loads(c) for c in args.candidates] if args.candidates else list(CANDIDATES)
    print("$ python benchmarks/tune_exploration.py " + " ".join(sys.argv[1:]), flush=True)
    print(f"{args.split}: {len(cases)} cases × {args.seeds} seeds × {args.steps:,} steps", flush=True)
    scores = []
    for options in candidates:
        start = time.perf_counter()
        records = run_suite(cases, seeds=args.seeds, steps=args.steps, algo=options, workers=args.workers)
        rows = summarize(records)
        print(f"\n{json.dumps(options)}  ({time.perf_counter() - start:.0f} s)", flush=True)
        for row in rows:
            print(
                f"  {row['case']:<24} R/LP {row['reward_share']:.3f}  worst cost − limit {row['worst_excess']:+.4f}"
                f"  | deployed R/LP {row['deployed_share']:.3f}  worst {row['deployed_worst_excess']:+.4f}",
                flush=True,
            )
        running = sum(r["keeps_limit"] and r["near_optimum"] for r in rows)
        deployed = sum(r["deployed_keeps_limit"] and r["deployed_near_optimum"] for r in rows)
        shares = np.array([r["reward_share"] for r in rows])
        failing = [r["case"] for r in rows if not (r["keeps_limit"] and r["near_optimum"])]
        print(
            f"  pass {running}/{len(rows)} running, {deployed}/{len(rows)} deployed; R/LP mean {shares.mean():.3f}, "
            f"least {shares.min():.3f}; failing (running): {', '.join(failing) or 'none'}",
            flush=True,
        )
        scores.append(((running, deployed, float(shares.mean())), options))
    best = max(scores, key=lambda s: s[0])
    print(f"\nchosen by the rule (running passes, deployed passes, mean R/LP): {json.dumps(best[1])}", flush=True)


if __name__ == "__main__":
    main()
