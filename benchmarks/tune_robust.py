"""
How the defaults of release 0.2 were chosen: alternatives of each departure from the paper, on the ``"tune"``
part of the benchmark suite only (:mod:`sb3_tripleqa.suite`; the held-out part is for reporting).

Every setting runs each tune case for 5 seeds × 5M steps; a case passes when every seed's running average cost
is at most its limit + 0.005 and the mean running reward is at least 90% of its LP optimum (the policy handed
back has the running averages as its figures, see ``benchmarks/../README.md``). The defaults are the row
``robust (defaults)``; each other row changes one thing of it, or is release 0.1's defaults.

    python benchmarks/tune_robust.py [--steps 5000000] [--seeds 5]     # about 20 minutes on 2 cores
    python benchmarks/tune_robust.py --backend ray --address auto       # on a Ray cluster (sb3_tripleqa.sweep)

The printed output of the run behind the defaults is kept in ``benchmarks/tune_robust.txt``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from sb3_tripleqa.benchmark import run_suite, summarize
from sb3_tripleqa.suite import suite_cases
from sb3_tripleqa.sweep import BACKENDS, session
from sb3_tripleqa.tripleqa.tripleqa import DEFAULTS_0_1


def settings(steps: int) -> list[tuple[str, dict]]:
    """(name, TripleQA keyword arguments): the defaults, release 0.1's, and one change of the defaults each."""
    return [
        ("robust (defaults)", {}),
        ("release 0.1 (paper schedule and queue signal, κ 0.0125, ε 0.04, no exploration)", DEFAULTS_0_1),
        ("queue reads the estimates (the paper's)", {"queue_signal": "estimate"}),
        ("fixed tightness ε = 0.01 instead of auto", {"tightness": 0.01}),
        ("η = K^(1/6) (the paper's)", {"eta": steps ** (1 / 6)}),
        ("η = K^(1/8)", {"eta": steps ** (1 / 8)}),
        ("frame length K^(1/2)", {"frame_length": round(steps ** 0.5)}),
        ("horizon K^0.3", {"horizon": steps**0.3}),
        ("initial value H (the paper's)", {"initial_value": steps ** (1 / 4)}),
        ("no exploration", {"exploration": 0.0}),
        ("exploration 0.02", {"exploration": 0.02}),
        ("bonus κ = 0.0125 (release 0.1's)", {"bonus_scale": 0.0125}),
    ]  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=5_000_000)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--workers", type=int, default=None, help="processes (Ray: CPUs); default: one per core")
    parser.add_argument("--backend", choices=BACKENDS, default="local", help="local processes or Ray tasks")
    parser.add_argument("--address", default=None, help="--backend ray: the cluster's address (default: this machine)")
    args = parser.parse_args()
    cases = suite_cases("tune")
    print(f"tune split: {len(cases)} cases × {args.seeds} seeds × {args.steps:,} steps; a case passes when every "
          "seed's cost <= limit + 0.005 and the mean reward >= 90% of the LP optimum (running averages)\n")  # fmt: skip
    print(f"{'setting':<86} {'pass':>6} {'min R/LP':>9} {'mean R/LP':>10} {'worst excess':>13}   failing cases")
    with session(args.backend, workers=args.workers, address=args.address):  # Ray: started once for every setting
        for name, algo in settings(args.steps):
            start = time.perf_counter()
            rows = summarize(run_suite(cases, args.seeds, args.steps, algo=algo, workers=args.workers,
                                       backend=args.backend, address=args.address))  # fmt: skip
            passed = [r for r in rows if r["keeps_limit"] and r["near_optimum"]]
            failing = [
                f"{r['case']} ({r['reward_share']:.3f}, {r['worst_excess']:+.4f})" for r in rows if r not in passed
            ]
            shares = np.array([r["reward_share"] for r in rows])
            print(f"{name:<86} {len(passed):>3}/{len(rows):<2} {shares.min():>9.3f} {shares.mean():>10.3f} "
                  f"{max(r['worst_excess'] for r in rows):>+13.4f}   {', '.join(failing) or '-'}"
                  f"   [{time.perf_counter() - start:.0f} s]", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
