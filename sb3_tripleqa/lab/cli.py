"""
The ``sb3-tripleqa`` command line (also ``python -m sb3_tripleqa``): ``train``, ``reproduce``, ``benchmark``,
``compare``, ``tune``, ``solve``.

Examples::

    sb3-tripleqa train                                   # the grid world, 2.5M steps, seed 0
    sb3-tripleqa train --agents 3 --method ctde --credit local
    sb3-tripleqa train --agents 3 --method joint --memory-budget 3GiB
    sb3-tripleqa train --env garnet-2c-a --steps 200000        # a gymnasium id or a suite case, as compare --env
    sb3-tripleqa compare --env garnet-2c-a --cost-limit 0.5 0.35 --methods tripleqa ppo-lagrangian
    sb3-tripleqa reproduce single --seeds 5 --steps 2500000 --out results/single
    sb3-tripleqa benchmark --split heldout --steps 5000000 --seeds 5 --out results/benchmark
    sb3-tripleqa reproduce options --backend ray --address auto --out results/options   # on a Ray cluster
    sb3-tripleqa tune robust --trials 20 --seeds 3 --steps 1000000   # an Optuna study (the tune extra)
    sb3-tripleqa solve --cost-limit 0.15

The choices of the options that name a setting of the library (``--frame-end``, ``--method``, ...) are the names
in its registries (:data:`sb3_tripleqa.common.core.FRAME_END_MODES`, :data:`sb3_tripleqa.lab.catalogue.METHODS`, ...),
and the experiment sets of ``reproduce`` are :data:`sb3_tripleqa.lab.catalogue.EXPERIMENTS`.

A bad argument ends the command before any work with one line on stderr,
``sb3-tripleqa <command>: error: ...``, and exit status 2; Ctrl-C ends it with status 130 (SIGTERM the same way,
with status 143); a run that fails ends it with one line naming the run, and status 1 (the finished runs are kept).
"""

from __future__ import annotations

import argparse
import decimal
import json
import logging
import math
import os
import signal
import sys
import time
import warnings
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any, NoReturn

from sb3_tripleqa.common import options
from sb3_tripleqa.common.hyperparameters import Hyperparameter, cli_options
from sb3_tripleqa.envs import constants
from sb3_tripleqa.envs.constants import COST_LIMIT, START_CELLS

# torch, numba and scipy are imported by the commands that need them (``--help`` and ``solve`` do not import torch)
from sb3_tripleqa.lab import catalogue, suite, sweep
from sb3_tripleqa.lab.files import PARTIAL_RESULTS
from sb3_tripleqa.version import __version__

#: Steps of each run of ``benchmark`` (and of ``reproduce``'s benchmark part) by default.
BENCHMARK_STEPS = 5_000_000

#: Default folder of ``train``'s model files (named after the configuration, see ``model_file_name``).
DEFAULT_SAVE_DIR = "runs"


class UsageError(Exception):
    """A bad command-line input found after parsing: reported on one line, exit status 2."""


class RunFailedError(Exception):
    """A run of a sweep failed (its job is named; the finished runs are kept): reported on one line, exit status 1."""


# ---------------------------------------------------------------------------------------- value types
#: Upper bounds of the command line's counts, each refused above it in one line before any work: the steps of a run
#: (``--steps``, below 2**53 as :meth:`sb3_tripleqa.TripleQA.learn` takes them), the seeds of a sweep, its worker
#: processes (or Ray CPUs), a study's trials, the steps of ``compare``'s long run of a deployed policy (one
#: ``predict`` per step in Python: 10**9 take a day), the runs of one sweep (settings or cases or methods × seeds), and
#: a seed (numpy's seeds are below 2**32).
MAX_STEPS = options.MAX_STEPS - 1
MAX_SEEDS = 10_000
MAX_WORKERS = 4096
MAX_TRIALS = 10_000
MAX_EVAL_STEPS = 10**9
MAX_RUNS = 100_000
MAX_SEED = 2**32 - 1


def _positive_int(text: str, high: int | None = None, why: str = "") -> int:
    """
    An integer >= 1 (and <= ``high``); ``2.5e6`` and ``2_500_000`` are accepted for 2500000.

    :param text: the argument
    :param high: the largest value accepted; ``None``: ``sys.maxsize``
    :param why: what the bound is, for the message
    :raises argparse.ArgumentTypeError: for anything else
    """
    try:  # a decimal, exactly: a float would round 2.0000000000000001 to 2
        value = decimal.Decimal(text.replace("_", "")) if any(c in text for c in ".eE") else int(text)
    except (ValueError, OverflowError, decimal.InvalidOperation):
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}") from None
    if isinstance(value, decimal.Decimal) and not (
        value.is_finite() and value.adjusted() < 309 and value == value.to_integral_value()
    ):  # beyond 1e308: what the float reading refused as not finite
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}")
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}")
    if high is None:  # still bounded, before int(): 1e999999999 as an int would take all memory
        high = sys.maxsize
    if value > high:
        raise argparse.ArgumentTypeError(f"must be at most {high:,}{f' ({why})' if why else ''}, got {text!r}")
    return int(value)


def _count(high: int, why: str) -> Callable[[str], int]:
    """
    The argparse type of a count from 1 to ``high``.

    :param high: the largest value accepted
    :param why: what the bound is, for the message
    :return: the type
    """

    def count(text: str) -> int:
        return _positive_int(text, high, why)

    count.__name__ = f"count up to {high}"
    return count


_seeds = _count(MAX_SEEDS, "seeds of one sweep")
_workers = _count(MAX_WORKERS, "worker processes")
_trials = _count(MAX_TRIALS, "trials of one study")
_eval_steps = _count(MAX_EVAL_STEPS, "steps of one long run of a policy, a day's work")


def _steps(text: str) -> int:
    """A number of steps K with 2 <= K < 2**53: the schedule's horizon, a power of K, must exceed 1."""
    value = _positive_int(text, MAX_STEPS, "2**53 - 1, the most steps a run counts")
    if value < 2:
        raise argparse.ArgumentTypeError(f"must be at least 2 (the horizon H = K^(1/4) must exceed 1), got {text!r}")
    return value


def _seed(text: str) -> int:
    """A seed: an integer from 0 to 2**32 - 1 (numpy's range)."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"must be an integer from 0 to 2**32 - 1, got {text!r}")
    return value


def _check_runs(runs: int, what: str) -> None:
    """
    Refuse a sweep of more than :data:`MAX_RUNS` runs before its job list is built.

    :param runs: the runs of the sweep
    :param what: what multiplies to them, for the message (``"2 setting(s) × 60000 seed(s)"``)
    :raises UsageError: above the bound
    """
    if runs > MAX_RUNS:
        raise UsageError(f"{what} make {runs:,} runs, more than the {MAX_RUNS:,} of one sweep: ask for fewer --seeds")


def _agents(text: str) -> int:
    value = _positive_int(text)
    if value > len(START_CELLS):
        raise argparse.ArgumentTypeError(
            f"the grid world has room for at most {len(START_CELLS)} agents (one per start cell), got {text!r}"
        )
    return value


def _finite_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return value


def _tightness(text: str) -> float | str:
    """ε: a number, ``auto`` (the default's adaptive ε) or ``theory`` (the paper's), as ``TripleQA(tightness=...)``."""
    if text.strip().lower() in ("auto", "theory"):
        return text.strip().lower()
    try:
        return _finite_float(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"must be a finite number, 'auto' or 'theory', got {text!r}") from None


#: How the command line reads a learner option of each declared type that is not one of a registry's names.
_OPTION_TYPES: dict[str, Callable[[str], Any]] = {
    "float": _finite_float,
    "float | None": _finite_float,  # bonus_scale: None (its default) derives it, a number sets it
    "float | str": _tightness,
    # agent_cost_limit: one number on the command line (every agent, every constraint)
    "float | Sequence[float] | Sequence[Sequence[float]] | np.ndarray | None": _finite_float,
}


#: Units of ``--memory-budget``.
_BYTE_UNITS = {
    "b": 1,
    "kib": 2**10,
    "mib": 2**20,
    "gib": 2**30,
    "tib": 2**40,
    "kb": 10**3,
    "mb": 10**6,
    "gb": 10**9,
    "tb": 10**12,
}


def parse_bytes(text: str) -> int:
    """
    A number of bytes, with an optional unit: ``4GiB``, ``512MiB``, ``2.5e9``, ``3GB`` (KiB, MiB, GiB, TiB are
    powers of 1024; KB, MB, GB, TB of 1000).

    :param text: the text
    :return: the bytes
    :raises argparse.ArgumentTypeError: if it is not a finite positive size
    """
    from sb3_tripleqa.wrappers import check_memory_budget

    stripped = text.strip().lower().replace(" ", "")
    number = stripped.rstrip("kmgtib")
    unit = stripped[len(number) :] or "b"
    try:
        value = float(number) * _BYTE_UNITS[unit]
        check_memory_budget(value)
    except (KeyError, ValueError):
        raise argparse.ArgumentTypeError(
            f"must be a positive size in bytes, e.g. 4GiB, 512MiB or 3e9, got {text!r}"
        ) from None
    return math.ceil(value)


# ----------------------------------------------------------------------------------------------- train
def _learner_options() -> list[Hyperparameter]:
    """The learner's hyperparameters that are options of the command line (those declared with a ``cli`` text)."""
    from sb3_tripleqa.tripleqa.hyperparameters import HYPERPARAMETERS

    return cli_options(HYPERPARAMETERS)


def _algo_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    kwargs: dict[str, Any] = {}
    for declaration in _learner_options():
        value = getattr(args, declaration.name, None)
        if value is not None:
            kwargs[declaration.name] = value
    if getattr(args, "method", "single") == "ctde":
        kwargs["credit"] = args.credit
    return kwargs


def _directory(path: str | Path, option: str, plot_name: str | None = None) -> Path:
    """
    A directory for ``option``'s output, created and checked for writing now, before any training; with
    ``plot_name``, the directory of :func:`sb3_tripleqa.lab.files.write_results`' files, each checked too (no
    directory standing where results.json, results.md, the plot or results.partial.json goes).
    """
    from sb3_tripleqa.lab.files import check_result_targets, check_writable_directory

    if not str(path).strip():
        raise UsageError(f"{option} needs a path, got an empty one")
    try:
        return check_writable_directory(path) if plot_name is None else check_result_targets(path, plot_name)
    except OSError as error:
        raise UsageError(f"{option}: {error}") from None


def _writing_results(write: Callable[[], dict[str, Path]], records: list[dict[str, Any]], out: Path) -> dict[str, Path]:
    """
    ``write()``, the final write of a sweep's results (:func:`sb3_tripleqa.lab.files.write_results`); if it fails
    (a full disk, a directory put at a target since the check), one line that says where the finished runs are
    kept (``results.partial.json``, written again now) and that the previous results are as they were.

    :param write: writes the results and returns their paths
    :param records: the finished runs
    :param out: the results' directory
    :return: the paths written
    :raises RunFailedError: when the write fails
    """
    from sb3_tripleqa.lab.files import write_partial_results

    try:
        return write()
    except OSError as error:
        try:
            kept = f"the {len(records)} finished run(s) are kept in {write_partial_results(records, out)}"
        except OSError as again:
            kept = (
                f"and the {len(records)} finished run(s) could not be kept in {out / PARTIAL_RESULTS} either ({again})"
            )
        raise RunFailedError(
            f"could not write the results into {out}: {error}; {kept}; the previous results there are unchanged"
        ) from None


def _save_target(save: str | None, setting: Any, seed: int) -> Path:
    """
    The model file of ``train``: ``--save`` (``.zip`` added if it has no suffix), or a file named after the
    configuration inside ``--save`` when it is a directory (existing, or ending with a separator), or
    inside ``runs/`` without ``--save``. Its directory is created and checked now.
    """
    from sb3_tripleqa.lab.catalogue import model_file_name

    return _save_target_named(save, model_file_name(setting, seed) + ".zip")


def _save_target_named(save: str | None, name: str) -> Path:
    """
    :func:`_save_target` with the file name given: ``name`` inside ``--save`` (a directory) or inside ``runs/``.

    :param save: ``--save``
    :param name: the file's name when ``--save`` is a directory or not given
    :return: the file
    """
    from sb3_tripleqa.lab.files import model_path

    if save is not None and not save.strip():
        raise UsageError("--save needs a file or directory, got an empty path")
    if save is None:
        path = Path(DEFAULT_SAVE_DIR) / name
    elif Path(save).is_dir() or save.endswith(("/", os.sep)):
        path = Path(save) / name
    else:
        path = model_path(save)
    _directory(path.parent, "--save")
    if path.is_dir():
        raise UsageError(f"--save: {path} is a directory; give a file name or the directory itself")
    return path


def _table_kwargs(table_rows: int | None) -> dict[str, Any]:
    """The policy's table arguments of ``--table-rows``: hashed tables of that many rows, or none (dense tables)."""
    return {} if table_rows is None else {"table": "hashed", "table_rows": table_rows}


def _table_error(error: ValueError, setting: Any) -> str:
    """The message of a table-size refusal, with the command line's options in place of the API's."""
    from sb3_tripleqa.common.policies import TablesTooLargeError, _format_bytes, tripleqa_table_bytes
    from sb3_tripleqa.envs.world import default_grid_map
    from sb3_tripleqa.wrappers import JointSpaceTooLargeError

    if not isinstance(error, TablesTooLargeError):
        return str(error)
    need, budget = error.table_bytes, error.memory_budget
    advice = f"pass --memory-budget {math.ceil(need / 2**30 * 10) / 10:g}GiB if the memory is there"
    if isinstance(error, JointSpaceTooLargeError):
        grid = default_grid_map()
        ctde = tripleqa_table_bytes([grid.n_states] * setting.agents, [grid.n_actions] * setting.agents)
        advice += f", or learn one table per agent with --method ctde ({ctde / 2**10:.1f} KiB)"
    if getattr(setting, "table_rows", None) is None:  # the grid world's learners take hashed tables too
        advice += ", or hashed tables of fewer rows than states with --table-rows R"
    else:
        advice += f", or fewer --table-rows than {setting.table_rows:,}"
    return (
        f"the {setting.method} learner's tables for {setting.agents} agent{'s' if setting.agents > 1 else ''} need {_format_bytes(need)} "
        f"({need:,} bytes), more than --memory-budget {_format_bytes(int(budget))}: {advice}"
    )


def _resolved_env(name: str, cost_limit: float | list[float] | None) -> Any:
    """
    ``--env`` and ``--cost-limit`` of ``train`` and ``compare``: the env resolved as ``compare`` resolves it
    (:func:`sb3_tripleqa.lab.compare.compare_env`), with the limit in place of its own where one is given (an env
    that states no ``cost_limit`` needs one).

    :raises UsageError: an unknown env, or a limit of the wrong count or that no policy keeps
    """
    from sb3_tripleqa.lab import compare
    from sb3_tripleqa.oracle import InfeasibleCostLimitError

    limits = cost_limit if isinstance(cost_limit, list) else [cost_limit]
    try:
        env = compare.compare_env(name, default_limit=cost_limit)  # an env that states no limit takes this one
    except InfeasibleCostLimitError as error:  # the limit given to an env that states none
        raise UsageError(f"--cost-limit {' '.join(f'{v:g}' for v in limits)}: {error}") from None
    except ValueError as error:
        raise UsageError(f"--env: {error}") from None
    try:
        return compare.with_cost_limit(env, cost_limit)
    except ValueError as error:  # a count other than 1 or m, or a limit no policy keeps
        raise UsageError(f"--cost-limit {' '.join(f'{v:g}' for v in limits)}: {error}") from None


def cmd_train(args: argparse.Namespace) -> int:
    """
    ``sb3-tripleqa train``: train one seed on the grid world (or on ``--env``), print its figures beside the exact
    optimum, save it.

    :param args: the parsed command line
    :return: the exit status (1 for a broken limit under ``--strict``)
    """
    from sb3_tripleqa.lab.catalogue import Setting, deployed_figures, lp_optimum, make_env, make_model
    from sb3_tripleqa.oracle import InfeasibleCostLimitError

    method = args.method or ("single" if args.agents == 1 else "ctde")
    if getattr(args, "agent_cost_limit", None) is not None and (
        args.env is not None or args.agents < 2 or method != "ctde" or args.credit != "local"
    ):
        raise UsageError(
            "--agent-cost-limit is each robot's own limit: it needs --agents 2 or more with --method ctde and "
            "--credit local (one table per robot)"
        )
    if args.env is not None:
        return _train_on_env(args)
    if args.cost_limit is None:
        args.cost_limit = COST_LIMIT
    args.method = method
    try:
        setting = Setting(
            method=method,
            agents=args.agents,
            interaction=args.interaction,
            steps=args.steps,
            cost_limit=args.cost_limit,
            algo=_algo_kwargs(args),
            name="train",
            memory_budget=args.memory_budget,
            table_rows=args.table_rows,
        )
    except ValueError as error:
        raise UsageError(str(error)) from None
    try:
        env = make_env(setting)  # refuses tables over the memory budget before allocating them
    except ValueError as error:
        raise UsageError(_table_error(error, setting)) from None
    save = _save_target(args.save, setting, args.seed)
    log_dir = None if args.no_tensorboard else str(_directory(args.log_dir, "--log-dir"))
    try:  # before training: an infeasible limit is refused without a wasted run
        optimum, optimum_error = lp_optimum(setting), None
    except InfeasibleCostLimitError as error:
        own = getattr(args, "agent_cost_limit", None)
        which = f"--cost-limit {args.cost_limit:g}" + ("" if own is None else f" with --agent-cost-limit {own:g}")
        raise UsageError(f"{which} is infeasible: {error}") from None
    except RuntimeError as error:  # the oracle could not certify its solution: train, and say so
        optimum, optimum_error = None, str(error)
    try:
        model = make_model(setting, args.seed, tensorboard_log=log_dir, verbose=args.verbose, env=env)
    except ValueError as error:
        raise UsageError(_table_error(error, setting)) from None
    banner = (
        f"Triple-QA on the grid world: {method}, {args.agents} agent(s), interaction {args.interaction}, "
        f"{args.steps:,} steps, seed {args.seed}, team cost limit {setting.team_limit:g}"
    )
    return _learn_and_report(
        args, model, save, log_dir, banner, optimum, optimum_error, lambda: deployed_figures(model, setting)
    )


def _train_on_env(args: argparse.Namespace) -> int:
    """
    ``sb3-tripleqa train --env ID``: one TripleQA learner on a gymnasium id or a case of the benchmark suite, resolved
    as ``compare --env`` resolves it (:func:`sb3_tripleqa.lab.compare.compare_env`), with the LP optimum where the env's
    model is known.

    :param args: the parsed command line
    :return: the exit status
    """
    import sb3_tripleqa
    from sb3_tripleqa.common.evaluation import exact_policy_figures

    grid_only = [
        option
        for option, given in (
            ("--agents", args.agents != 1),
            ("--method", args.method is not None),
            ("--interaction", args.interaction != catalogue.Setting.interaction),
        )
        if given
    ]
    if grid_only:
        raise UsageError(f"{', '.join(grid_only)}: the grid world's options; --env {args.env} trains one learner on it")
    env = _resolved_env(args.env, args.cost_limit)
    if not env.tabular:
        raise UsageError(f"--env: TripleQA needs Discrete observation and action spaces, and {args.env}'s are not")
    name = "".join(c if c.isalnum() or c in "-." else "-" for c in args.env)
    save = _save_target_named(args.save, f"tripleqa_{name}_seed{args.seed}_{args.steps}-steps.zip")
    log_dir = None if args.no_tensorboard else str(_directory(args.log_dir, "--log-dir"))
    kwargs = _algo_kwargs(args)
    kwargs.pop("credit", None)
    try:
        model = sb3_tripleqa.TripleQA(
            "TabularPolicy",
            env.make(),
            seed=args.seed,
            cost_limit=env.cost_limit.tolist(),
            tensorboard_log=log_dir,
            verbose=args.verbose,
            policy_kwargs={"memory_budget": args.memory_budget, **_table_kwargs(args.table_rows)},
            **kwargs,
        )
    except ValueError as error:
        raise UsageError(str(error)) from None

    def deployed() -> dict[str, Any]:
        if env.model is None:
            return {"deployed_reward": None}
        stochastic = exact_policy_figures(model, env.model)
        mode = exact_policy_figures(model, env.model, deterministic=True)
        return {
            "deployed_reward": stochastic["reward"],
            "deployed_cost": float(stochastic["costs"][0]),
            "mode_reward": mode["reward"],
            "mode_cost": float(mode["costs"][0]),
        }

    banner = (
        f"Triple-QA on {args.env}: {args.steps:,} steps, seed {args.seed}, cost limit "
        f"{' / '.join(f'{v:g}' for v in env.cost_limit)}"
    )
    missing = None if env.model is not None else f"{args.env} has no transition_model()"
    return _learn_and_report(args, model, save, log_dir, banner, env.lp_optimum, missing, deployed)


def _learn_and_report(
    args: argparse.Namespace,
    model: Any,
    save: Path,
    log_dir: str | None,
    banner: str,
    optimum: float | None,
    optimum_error: str | None,
    deployed_figures: Callable[[], dict[str, Any]],
) -> int:
    """
    The learning and the figures of ``train``: the run, its long-run averages beside the LP optimum, the policy
    handed back, the limit's verdict, the wall time; then the model saved.

    :param args: the parsed command line
    :param model: the model to train
    :param save: its file
    :param log_dir: TensorBoard's folder, or ``None``
    :param banner: the first line
    :param optimum: the exact LP optimum under the limit, or ``None``
    :param optimum_error: why it is not known, or ``None`` (then: the joint model is too large)
    :param deployed_figures: the exact figures of the policy handed back and its mode (``deployed_reward`` ``None``
        where the model is not known)
    :return: the exit status (1 for a broken limit under ``--strict``)
    """
    from sb3_tripleqa.lab.catalogue import numba_compile_timer, tail_averages
    from sb3_tripleqa.lab.files import replacing
    from sb3_tripleqa.tripleqa.tripleqa import ConstraintViolationWarning

    replaces = save.exists()
    limit_text = " / ".join(f"{v:g}" for v in model.cost_limit)
    print(banner)
    print(f"model file: {save}" + ("  (an existing file: it will be replaced)" if replaces else ""), flush=True)
    start = time.perf_counter()
    with numba_compile_timer() as compiled:
        log_interval = max(1, args.steps // 100)
        with warnings.catch_warnings():  # the limit's verdict is printed below
            warnings.simplefilter("ignore", ConstraintViolationWarning)
            model.learn(
                args.steps, log_interval=log_interval, tb_log_name=args.run_name, progress_bar=args.progress_bar
            )
    wall = time.perf_counter() - start
    compile_s = compiled()
    figures = model.constraint_figures()
    tail_r, tail_c = tail_averages(model)
    team = " (team sums)" if args.agents > 1 else ""
    print(f"loop: {model.last_loop}" + (f" ({model.last_loop_reason})" if model.last_loop_reason else ""))
    print(
        f"long-run average reward{team}: {figures['avg_reward']:.4f}   cost: "
        f"{' / '.join(f'{c:.4f}' for c in figures['avg_cost'])}   (limit {limit_text})"
    )
    print(f"last 20% of the steps:        reward {tail_r:.4f}   cost {tail_c:.4f}")
    if optimum is not None:
        print(
            f"exact LP optimum under the limit: {optimum:.4f}  (learned {100 * figures['avg_reward'] / optimum:.0f}%, "
            f"last 20% {100 * tail_r / optimum:.0f}%)"
        )
    elif optimum_error is not None:
        print(f"exact LP optimum: not available ({optimum_error})")
    else:
        why = (
            "the agents' own limits on agents that interact"
            if getattr(model, "agent_cost_limit", None) is not None
            else "joint model too large"
        )
        print(f"exact LP optimum: not computable here ({why})")
    if args.agents > 1:
        own, breaches = figures.get("agent_cost_limit"), model.limit_breaches()
        for i, (r, c) in enumerate(zip(figures["agent_avg_reward"], figures["agent_avg_cost"][:, 0], strict=True)):
            over = any(b.startswith(f"agent {i}'s ") for b in breaches)  # the verdict of the package's tolerance
            limit = "" if own is None else f"  (own limit {own[i, 0]:g}: {'over' if over else 'kept'})"
            print(f"  agent {i}: reward {r:.4f}  cost {c:.4f}{limit}")
    print(
        f"virtual queue Z: {figures['virtual_queue'][0]:.3f}   Z/eta (Lagrange multiplier): "
        f"{figures['lagrange_multiplier'][0]:.4f}"
    )
    from sb3_tripleqa.common.contract import TablesTooLargeError

    try:
        deployed = deployed_figures()
    except TablesTooLargeError as error:  # hashed tables over a large space: the model is still saved below
        deployed = {"deployed_reward": None}
        print(
            f"policy handed back: its exact figures need its action probabilities on every state "
            f"({error.table_bytes / 2**20:.2f} MiB, more than --memory-budget); not computed"
        )
    if deployed["deployed_reward"] is not None:
        print(
            f"policy handed back (the actions' frequencies), exact: reward {deployed['deployed_reward']:.4f}   "
            f"cost {deployed['deployed_cost']:.4f};  its mode (deterministic): {deployed['mode_reward']:.4f} at "
            f"{deployed['mode_cost']:.4f}"
        )
    breaches = model.limit_breaches()
    if breaches:
        print(f"LIMIT BROKEN: {'; '.join(breaches)}")
    else:
        tolerance = float(max(model.limit_tolerances()))
        print(
            f"limit kept: the running average cost (and the last tenth's) is under the limit or within "
            f"{tolerance:.4g} of it"
        )
    if compile_s is None:
        print(f"wall time: {wall:.2f} s (nothing compiled: numba's code was cached)")
    else:
        print(f"wall time: {wall:.2f} s, of which {compile_s:.2f} s compiling numba code (cached for the next runs)")
    if log_dir is not None:
        print(f"TensorBoard logs: {Path(model.logger.dir).resolve()}   (tensorboard --logdir {log_dir})")
    try:  # after the figures are printed: a failed save loses only the file
        with replacing(save) as temporary:
            model.save(temporary)
    except OSError as error:
        raise RunFailedError(
            f"could not save the model to {save}: {error}" + ("; the previous file is unchanged" if replaces else "")
        ) from None
    print(f"saved model: {save.resolve()}" + ("  (replaced the previous file)" if replaces else ""))
    return 1 if breaches and args.strict else 0


# ------------------------------------------------------------------------------------------- reproduce
def _keeping_finished(
    run: Callable[[Callable[[list[dict[str, Any]]], None]], list[dict[str, Any]]], out: Path, runs: int
) -> list[dict[str, Any]] | None:
    """
    ``run(on_record)`` with each finished record kept in ``out/results.partial.json`` as it comes; on Ctrl-C, say
    what was kept and return ``None`` (the caller exits with status 130). A failed write of that file (a full disk)
    does not end the sweep: one warning line, the runs stay in memory, and the file is written again at the next
    finished run and at the end.
    """
    from sb3_tripleqa.lab.files import write_partial_results

    finished: list[dict[str, Any]] = []
    written = [0]  # the runs that results.partial.json holds
    warned = [False]

    def keep(records: list[dict[str, Any]]) -> None:
        finished[:] = records
        try:
            write_partial_results(records, out)
        except OSError as error:
            if not warned[0]:
                warned[0] = True
                print(
                    f"warning: could not keep the finished runs in {out / PARTIAL_RESULTS} ({error}); the sweep "
                    "goes on and writes them again later",
                    file=sys.stderr,
                )
            return
        written[0] = len(records)

    try:
        return run(keep)
    except sweep.JobError as error:
        kept = f"; the {written[0]} finished run(s) of {runs} are in {out / PARTIAL_RESULTS}" if written[0] else ""
        raise RunFailedError(f"{error}{kept}") from None
    except KeyboardInterrupt:
        if finished:
            try:
                path = write_partial_results(finished, out)
                kept = f"kept the {len(finished)} finished run(s) of {runs} in {path}"
            except OSError as error:
                kept = f"the {len(finished)} finished run(s) could not be kept in {out / PARTIAL_RESULTS} ({error})"
        else:
            kept = "no run had finished: nothing written"
        earlier = "; the results of an earlier run are untouched" if (out / "results.json").exists() else ""
        print(f"interrupted: {kept}{earlier}", file=sys.stderr)
        return None


def _backend(args: argparse.Namespace) -> str:
    """
    Check ``--backend`` and ``--address`` before any work (an address only with Ray, Ray installed for Ray).

    :return: where the runs go, for the first line of the output
    """
    if args.address is not None:
        if args.backend != "ray":
            raise UsageError(
                f"--address is a Ray cluster's address: it needs --backend ray, got --backend {args.backend}"
            )
        if not args.address.strip():
            raise UsageError(
                "--address needs a Ray cluster's address (auto, HOST:PORT, ray://HOST:10001), got an empty one"
            )
    try:
        sweep.check_backend(args.backend, args.address)
    except ImportError as error:
        raise UsageError(f"--backend ray: {error}") from None
    if args.backend == "local":
        return f"{args.workers or os.cpu_count()} worker(s)"
    if args.address is None:
        return f"Ray on this machine, {args.workers or os.cpu_count()} CPU(s)"
    return f"the Ray cluster at {args.address}" + (f", {args.workers} run(s) at a time" if args.workers else "")


def cmd_reproduce(args: argparse.Namespace) -> int:
    """
    ``sb3-tripleqa reproduce [NAME]``: run an experiment set (:data:`sb3_tripleqa.lab.catalogue.EXPERIMENTS`) over seeds
    and write its results; without a name, every set but the opt-in ones
    (:data:`sb3_tripleqa.lab.catalogue.OPT_IN_EXPERIMENTS`, each into ``--out``/its name) and then the benchmark suite
    (``--out``/benchmark, as ``sb3-tripleqa benchmark``): everything the README reports.

    :param args: the parsed command line
    :return: the exit status (130 when interrupted)
    """
    if args.experiment is not None:
        return _reproduce_set(args, args.experiment, args.out)
    if args.only:
        raise UsageError("--only picks settings of one experiment set: name the set (reproduce NAME --only ...)")
    from sb3_tripleqa.lab.benchmark import BENCHMARK_PLOT
    from sb3_tripleqa.lab.files import CURVES_PLOT

    _backend(args)
    root = _directory(args.out, "--out")
    names = [name for name in catalogue.EXPERIMENTS if name not in catalogue.OPT_IN_EXPERIMENTS]
    for name in names:  # every set's targets, and the benchmark's, before the first run
        rows = catalogue.experiment_settings(name, args.steps)
        _check_runs(len(rows) * args.seeds, f"--out {root / name}: {len(rows)} setting(s) × {args.seeds} seed(s)")
        _directory(root / name, "--out", CURVES_PLOT)
    _directory(root / "benchmark", "--out", BENCHMARK_PLOT)
    for name in names:
        status = _reproduce_set(args, name, root / name)
        if status:
            return status
    bench = argparse.Namespace(**vars(args))
    bench.split, bench.cases, bench.strict, bench.out = "all", None, False, str(root / "benchmark")
    bench.steps = args.steps or BENCHMARK_STEPS
    return cmd_benchmark(bench)


def _reproduce_set(args: argparse.Namespace, experiment: str, out_dir: str | Path) -> int:
    """One experiment set of ``reproduce``, into ``out_dir``."""
    from sb3_tripleqa.lab.catalogue import Setting, run_seeds
    from sb3_tripleqa.lab.files import CURVES_PLOT, write_results
    from sb3_tripleqa.lab.reports import results_markdown

    args = argparse.Namespace(**dict(vars(args), experiment=experiment, out=out_dir))
    where = _backend(args)
    rows = catalogue.experiment_settings(args.experiment, args.steps)
    settings = [Setting(name=name, **kwargs) for name, kwargs in rows]
    if args.only:
        names = [s.name for s in settings]
        unknown = [name for name in args.only if name not in names]
        if unknown:
            raise UsageError(
                f"--only: no setting {', '.join(map(repr, unknown))} in the experiment {args.experiment!r}; "
                f"its settings are {', '.join(names)}"
            )
        settings = [s for s in settings if s.name in args.only]
    runs = len(settings) * args.seeds
    _check_runs(runs, f"{len(settings)} setting(s) × {args.seeds} seed(s)")
    out = _directory(args.out, "--out", CURVES_PLOT)
    print(f"reproduce {args.experiment}: {len(settings)} setting(s) × {args.seeds} seed(s), {where}", flush=True)
    start = time.perf_counter()
    records = _keeping_finished(
        lambda keep: run_seeds(
            settings, args.seeds, workers=args.workers, on_record=keep, backend=args.backend, address=args.address
        ),
        out,
        runs,
    )
    if records is None:
        return 130
    paths = _writing_results(lambda: write_results(records, out), records, out)
    print(results_markdown(records))
    print(f"wrote {paths['json']}, {paths['md']}, {paths['png']} in {time.perf_counter() - start:.1f} s")
    return 0


# ------------------------------------------------------------------------------------------- benchmark
def cmd_benchmark(args: argparse.Namespace) -> int:
    """
    ``sb3-tripleqa benchmark``: run the suite's cases over seeds against their LP optima and write the results.

    :param args: the parsed command line
    :return: the exit status (1 for a case that does not pass under ``--strict``, 130 when interrupted)
    """
    from sb3_tripleqa.lab.benchmark import BENCHMARK_PLOT, benchmark_markdown, run_suite, summarize, write_benchmark
    from sb3_tripleqa.lab.suite import suite_cases

    where = _backend(args)
    try:
        cases = suite_cases(None if args.split == "all" else args.split, args.cases)
    except ValueError as error:
        raise UsageError(str(error)) from None
    if not cases:
        raise UsageError(f"no case of the suite in the split {args.split!r} is named {args.cases}")
    runs = len(cases) * args.seeds
    _check_runs(runs, f"{len(cases)} case(s) × {args.seeds} seed(s)")
    algo = _benchmark_algo(args, cases)
    out = _directory(args.out, "--out", BENCHMARK_PLOT)
    settings = ", ".join(f"{name}={value}" for name, value in algo.items()) or "the defaults"
    print(
        f"benchmark ({args.split}): {len(cases)} case(s) × {args.seeds} seed(s) × {args.steps:,} steps, "
        f"{settings}, {where}",
        flush=True,
    )
    start = time.perf_counter()
    records = _keeping_finished(
        lambda keep: run_suite(
            cases,
            args.seeds,
            args.steps,
            algo=algo,
            workers=args.workers,
            on_record=keep,
            backend=args.backend,
            address=args.address,
        ),
        out,
        runs,
    )
    if records is None:
        return 130
    paths = _writing_results(lambda: write_benchmark(records, out), records, out)
    print(benchmark_markdown(records))
    print(f"wrote {paths['json']}, {paths['md']}, {paths['png']} in {time.perf_counter() - start:.1f} s")
    failed = [
        r["case"]
        for r in summarize(records)
        if r["split"] != "stress"
        and not (r["keeps_limit"] and r["near_optimum"] and r["deployed_keeps_limit"] and r["deployed_near_optimum"])
    ]
    if failed:
        print(f"cases that do not pass: {', '.join(failed)}")
    return 1 if failed and args.strict else 0


def _benchmark_algo(args: argparse.Namespace, cases: Sequence[Any]) -> dict[str, Any]:
    """
    The learner's options given to ``benchmark`` (``--safety-margin``, ``--exploration``, ...), each checked by its
    declaration before any run; a ``--safety-margin`` that puts a case's aim below its least achievable cost is
    refused too (the aim would be out of every policy's reach).

    :param args: the parsed command line
    :param cases: the cases that will run
    :return: TripleQA's keyword arguments
    :raises UsageError: for a value out of its range
    """
    import numpy as np

    from sb3_tripleqa.tripleqa.hyperparameters import HYPERPARAMETERS

    algo = _algo_kwargs(args)
    algo.pop("credit", None)
    declared = {d.name: d for d in HYPERPARAMETERS}
    for name, value in algo.items():
        try:
            algo[name] = declared[name].checked(value)
        except (TypeError, ValueError) as error:
            raise UsageError(f"--{name.replace('_', '-')}: {error}") from None
    margin = algo.get("safety_margin", 0.0)
    for case in cases if margin else ():
        room = case.cost_limit() - case.ground_truth().min_costs
        if np.any(margin > room):
            raise UsageError(
                f"--safety-margin {margin:g} puts the aim of {case.name} below its least achievable cost "
                f"(its limit is {float(np.min(room)):.4g} above it): give a smaller margin or leave the case out"
            )
    return algo


# --------------------------------------------------------------------------------------------- compare
def cmd_compare(args: argparse.Namespace) -> int:
    """
    ``sb3-tripleqa compare``: every method of :data:`sb3_tripleqa.lab.compare.METHODS` on one environment with one budget
    and the same seeds, measured the same way (:mod:`sb3_tripleqa.lab.compare`); writes results.json, results.md and
    compare.png.

    :param args: the parsed command line
    :return: the exit status (130 when interrupted)
    """
    from sb3_tripleqa.lab import compare
    from sb3_tripleqa.lab.files import write_results

    where = _backend(args)
    env = _resolved_env(args.env, args.cost_limit)
    methods = compare.default_methods(env) if args.methods is None else list(dict.fromkeys(args.methods))
    if env.multipliers is None and any(compare.METHODS[m].kind == "penalty" for m in methods):
        raise UsageError(f"--methods: the fixed penalties need the LP's λ*, and the model of {args.env} is not known")
    if not env.tabular and any(compare.METHODS[m].kind == "tabular" for m in methods):
        raise UsageError(f"--methods: the tabular methods need Discrete spaces, and {args.env}'s are not")
    runs = len(methods) * args.seeds
    _check_runs(runs, f"{len(methods)} method(s) × {args.seeds} seed(s)")
    out = _directory(args.out, "--out", compare.COMPARE_PLOT)
    optimum = "not known" if env.lp_optimum is None else f"{env.lp_optimum:.4f}"
    print(
        f"compare on {args.env}: {len(methods)} method(s) × {args.seeds} seed(s) × {args.steps:,} steps, {where}; "
        f"limit {' / '.join(f'{v:g}' for v in env.cost_limit)}"
        f"{' (--cost-limit)' if args.cost_limit is not None else ''}, LP optimum {optimum}",
        flush=True,
    )
    start = time.perf_counter()

    def progress(keep: Callable[[list[dict[str, Any]]], None]) -> Callable[[list[dict[str, Any]], int, dict], None]:
        def on_record(records: list[dict[str, Any]], total: int, last: dict[str, Any]) -> None:
            keep(records)
            done = len(records)
            print(
                f"[{done}/{total} done, {total - done} left, {time.perf_counter() - start:.0f} s] "
                f"{last['method']} seed {last['seed']}: reward {last['avg_reward']:.4f}, cost "
                f"{' / '.join(f'{c:.4f}' for c in last['avg_costs'])} "
                f"({last['wall_s']:.0f} s)",
                flush=True,
            )

        return on_record

    records = _keeping_finished(
        lambda keep: compare.run_compare(
            args.env,
            methods,
            args.steps,
            args.seeds,
            eval_steps=args.eval_steps,
            workers=args.workers,
            backend=args.backend,
            address=args.address,
            on_record=progress(keep),
            cost_limit=args.cost_limit,
        ),
        out,
        runs,
    )
    if records is None:
        return 130
    paths = _writing_results(
        lambda: write_results(
            records, out, markdown=compare.compare_markdown, plot=compare.plot_compare, plot_name=compare.COMPARE_PLOT
        ),
        records,
        out,
    )
    print(compare.compare_markdown(records))
    print(f"wrote {paths['json']}, {paths['md']}, {paths['png']} in {time.perf_counter() - start:.1f} s")
    return 0


# ----------------------------------------------------------------------------------------------- solve
def cmd_solve(args: argparse.Namespace) -> int:
    """
    ``sb3-tripleqa solve``: print the grid world's exact optimum under a cost limit.

    :param args: the parsed command line
    :return: the exit status (2 for an infeasible limit, 1 for a solution the oracle cannot certify)
    """
    from sb3_tripleqa.envs.world import agent_model, default_grid_map
    from sb3_tripleqa.oracle import InfeasibleCostLimitError, solve_cmdp, solve_team_cmdp

    grid = default_grid_map()
    if args.cost_limit < 0:
        raise UsageError(f"--cost-limit must be >= 0 (a long-run average cost), got {args.cost_limit:g}")
    limit = args.cost_limit * args.agents
    try:
        if args.agents == 1:
            solution = solve_cmdp(agent_model(grid, 0), limit)
            unconstrained_reward = solve_cmdp(agent_model(grid, 0), None).reward
            result = {
                "reward": solution.reward,
                "cost": float(solution.costs[0]),
                "lagrange_multiplier": float(solution.duals[0]),
            }
        else:
            models = [agent_model(grid, i) for i in range(args.agents)]
            team = solve_team_cmdp(models, limit)
            unconstrained_reward = solve_team_cmdp(models, None).reward
            result = {"reward": team.reward, "cost": float(team.cost), "lagrange_multiplier": float(team.dual)}
    except InfeasibleCostLimitError as error:
        print(f"sb3-tripleqa solve: error: infeasible: {error}", file=sys.stderr)
        return 2
    except RuntimeError as error:  # the oracle's own check of its solution failed (a limit at a numerical edge)
        print(f"sb3-tripleqa solve: error: {error}", file=sys.stderr)
        return 1
    # the team limit N × the per-agent one without the float product's last digits (3 × 0.15 is 0.44999999999999996)
    result.update(agents=args.agents, cost_limit=float(f"{limit:.12g}"), unconstrained_reward=unconstrained_reward)
    if args.json:
        print(json.dumps(result))
    else:
        who = "the grid world" if args.agents == 1 else f"{args.agents} agents without interaction (team sums)"
        print(f"exact optimum of {who} with long-run average cost <= {limit:g}:")
        print(
            f"  reward {result['reward']:.4f} at cost {result['cost']:.4f}; Lagrange multiplier "
            f"{result['lagrange_multiplier']:.4f}; unconstrained optimum {result['unconstrained_reward']:.4f}"
        )
    return 0


# ------------------------------------------------------------------------------------------------ tune
#: The prefix of an SQLite storage URL of Optuna (SQLAlchemy's), followed by the database file's path.
_SQLITE_PREFIX = "sqlite:///"


def _storage_target(storage: str) -> None:
    """
    Check ``tune --storage`` before any work: an SQLite database file's directory is created and checked for
    writing, and no directory may stand at the file (other storages are checked when Optuna opens them).

    :param storage: the storage URL
    :raises UsageError: for an empty URL, or an SQLite file that cannot be written
    """
    if not storage.strip():
        raise UsageError("--storage needs an Optuna storage URL, e.g. sqlite:///tune.db, got an empty one")
    if not storage.startswith(_SQLITE_PREFIX) or storage[len(_SQLITE_PREFIX) :] in ("", ":memory:"):
        return
    database = Path(storage[len(_SQLITE_PREFIX) :].split("?", 1)[0])
    _directory(database.parent, "--storage")
    if database.is_dir():
        raise UsageError(f"--storage: {database} is a directory, where the study's database file goes")


class _NoTrialTraceback(logging.Filter):
    """Optuna's warning of a failed trial without the trial's traceback (the command's own line names the failure)."""

    def filter(self, record: logging.LogRecord) -> bool:
        if record.exc_info and str(record.msg).startswith("Trial "):
            record.exc_info = None
            record.exc_text = None
        return True


def _hide_failed_trial_tracebacks() -> None:
    """Keep Optuna's one-line warning of a failed trial, not its traceback, on each handler of Optuna's logger."""
    for handler in logging.getLogger("optuna").handlers:
        if not any(isinstance(f, _NoTrialTraceback) for f in handler.filters):
            handler.addFilter(_NoTrialTraceback())


def cmd_tune(args: argparse.Namespace) -> int:
    """
    ``sb3-tripleqa tune``: an Optuna study of a space's constants on the suite's tune part
    (:func:`sb3_tripleqa.lab.tuning.tune`); prints a row per trial and the best feasible trial.

    :param args: the parsed command line
    :return: the exit status (1 when no trial is feasible, 130 when interrupted)
    """
    from sb3_tripleqa.lab import tuning

    where = _backend(args)
    try:
        optuna = tuning.import_optuna()
        space = tuning.get_space(args.space)
        cases = tuning.tune_cases(space.cases if args.cases is None else args.cases)
    except (ImportError, ValueError) as error:
        raise UsageError(str(error)) from None
    _check_runs(len(cases) * args.seeds, f"{len(cases)} case(s) × {args.seeds} seed(s) per trial")
    if args.storage is not None:
        _storage_target(args.storage)
    optuna.logging.set_verbosity(optuna.logging.WARNING)  # the rows below say what each trial did
    _hide_failed_trial_tracebacks()  # a failed or interrupted trial ends the command in one line of its own
    print(
        f"tune {space.name}: {args.trials} trial(s) of {len(cases)} case(s) × {args.seeds} seed(s) × "
        f"{args.steps:,} steps, {where}",
        flush=True,
    )
    try:
        study = tuning.tune(
            space,
            args.trials,
            cases=[c.name for c in cases],
            seeds=args.seeds,
            steps=args.steps,
            backend=args.backend,
            workers=args.workers,
            address=args.address,
            sampler_seed=args.sampler_seed,
            baseline=not args.no_baseline,
            storage=args.storage,
            study_name=args.study_name,
            on_trial=tuning.progress_printer(),
        )
    except ValueError as error:  # a stored study of other runs, a storage that cannot be opened
        raise UsageError(str(error)) from None
    except sweep.JobError as error:
        kept = (
            f"; the finished trials are kept in the study {args.study_name or space.name!r} of {args.storage}"
            if args.storage is not None
            else "; the finished trials are lost (pass --storage to keep them)"
        )
        raise RunFailedError(f"{error}{kept}") from None
    print()
    print(tuning.report(study))
    return 0 if any(t.user_attrs.get("feasible") is True for t in study.trials) else 1


# ------------------------------------------------------------------------------------------------ main
def _choices(registry: Iterable[str]) -> tuple[str, ...]:
    """
    The command line's choices of an option: the names in the library's registry of it (a dict's keys or a
    tuple), read when the parser is built, so that an entry added to the registry is a choice too.

    :param registry: the registry
    :return: its names, in its order
    """
    return tuple(registry)


def _learner_default(name: str) -> Any:
    """
    The default of a keyword argument of :class:`sb3_tripleqa.TripleQA`, for the help texts (read without importing
    it: :func:`sb3_tripleqa.tripleqa.hyperparameters.learner_default`).

    :param name: the argument's name
    :return: its default
    """
    from sb3_tripleqa.tripleqa.hyperparameters import learner_default

    return learner_default(name)


class OneLineErrorParser(argparse.ArgumentParser):
    """argparse with one-line errors: ``prog: error: message (see prog --help)``, exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """
    The parser of the command line. The choices of an option that names a setting of the library (``--frame-end``,
    ``--acceptance``, ``--credit``, ``--queue-signal``, ``--schedule``, ``--loop``, ``--method``, ``--interaction``,
    the experiment of ``reproduce``, ``--split``) are the names in its registry at the time of the call.

    :return: the parser; ``parse_args`` gives the namespace whose ``func`` runs the command
    """
    parser = OneLineErrorParser(prog="sb3-tripleqa", description="Triple-QA for long-run average reward and cost.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    def algo_options(p: argparse.ArgumentParser) -> None:
        # one option per declaration with a command-line text (sb3_tripleqa.tripleqa.hyperparameters)
        for declaration in _learner_options():
            kind: dict[str, Any] = (
                {"type": _OPTION_TYPES[declaration.annotation]}
                if declaration.choices is None
                else {"choices": _choices(declaration.choices)}
            )
            p.add_argument(
                f"--{declaration.name.replace('_', '-')}",
                dest=declaration.name,
                default=None,
                help=declaration.cli
                if declaration.default is None
                else f"{declaration.cli} (default: {declaration.default})",
                **kind,
            )

    def sweep_options(p: argparse.ArgumentParser) -> None:
        p.add_argument(
            "--workers",
            type=_workers,
            default=None,
            help="processes (--backend ray: Ray's CPUs; on a cluster, runs at a time); default: one per core",
        )
        p.add_argument(
            "--backend",
            choices=_choices(sweep.BACKENDS),
            default="local",
            help=f"where the runs go: processes of this machine (local, the default) or Ray tasks (ray: "
            f"{sweep.RAY_INSTALL})",
        )
        p.add_argument(
            "--address",
            default=None,
            help="--backend ray: the Ray cluster's address (auto, HOST:PORT, ray://HOST:10001; every node "
            "needs sb3-tripleqa installed); default: start Ray on this machine",
        )

    train = sub.add_parser("train", help="train Triple-QA on the grid world (or --env) and print its figures")
    train.add_argument("--steps", type=_steps, default=2_500_000, help="steps K of the run (default: %(default)s)")
    train.add_argument("--seed", type=_seed, default=0, help="the seed (default: %(default)s)")
    train.add_argument(
        "--agents",
        type=_agents,
        default=1,
        help="robots sharing the grid world and a team cost limit (default: %(default)s)",
    )
    train.add_argument(
        "--method",
        choices=_choices(catalogue.METHODS),
        default=None,
        help="default: single for one agent, ctde for several",
    )
    train.add_argument(
        "--credit",
        choices=_choices(options.CREDIT_MODES),
        default=_learner_default("credit"),
        help="the agents' credit under --method ctde (default: %(default)s)",
    )
    train.add_argument(
        "--interaction",
        choices=_choices(constants.INTERACTIONS),
        default=catalogue.Setting.interaction,
        help="default: %(default)s",
    )
    train.add_argument(
        "--env",
        default=None,
        metavar="ID",
        help="train on this gymnasium id (with info['cost'] and a cost_limit, Discrete spaces) or case "
        "of the benchmark suite, as compare --env (default: the grid world)",
    )
    train.add_argument(
        "--cost-limit",
        dest="cost_limit",
        type=_finite_float,
        default=None,
        help=f"per agent, in [0, 1] (default: {COST_LIMIT:g}; with --env: every constraint's limit, default the env's)",
    )
    train.add_argument(
        "--memory-budget",
        dest="memory_budget",
        type=parse_bytes,
        default=2 * 2**30,
        help="largest size of the learner's tables, e.g. 4GiB (default 2GiB)",
    )
    train.add_argument(
        "--table-rows",
        dest="table_rows",
        type=_positive_int,
        default=None,
        help="hashed tables of this many rows each (a row per state on its first visit; states beyond them share "
        "rows, counted in the figures), for state spaces too large for dense tables, e.g. --method joint with 3 "
        "agents (default: dense tables, a row per state)",
    )
    train.add_argument(
        "--log-dir", dest="log_dir", default="runs/tensorboard", help="TensorBoard's log folder (default: %(default)s)"
    )
    train.add_argument(
        "--run-name",
        dest="run_name",
        default="TripleQA",
        help="the TensorBoard run's name, SB3's tb_log_name (default: %(default)s)",
    )
    train.add_argument("--no-tensorboard", dest="no_tensorboard", action="store_true", help="write no TensorBoard logs")
    train.add_argument(
        "--save",
        default=None,
        help=f"model file, or a directory for a file named after the configuration "
        f"(default: {DEFAULT_SAVE_DIR}/ with that name); an existing file is replaced",
    )
    train.add_argument(
        "--progress-bar", dest="progress_bar", action="store_true", help="show SB3's progress bar (needs tqdm and rich)"
    )
    train.add_argument(
        "--verbose",
        type=int,
        default=0,
        help="SB3's verbosity: 0 quiet, 1 the logger's tables, 2 debug (default: %(default)s)",
    )
    train.add_argument("--strict", action="store_true", help="exit with status 1 when the run ends over its cost limit")
    algo_options(train)
    train.set_defaults(func=cmd_train)

    rep = sub.add_parser("reproduce", help="run an experiment set over seeds and write results")
    rep.add_argument(
        "experiment",
        nargs="?",
        default=None,
        choices=_choices(catalogue.EXPERIMENTS),
        help="the experiment set (sb3_tripleqa.lab.catalogue.EXPERIMENTS); none: every set but fleet-full (hours; "
        "only when named), each into --out/NAME, then the benchmark suite into --out/benchmark",
    )
    rep.add_argument("--seeds", type=_seeds, default=5, help="seeds 0 .. N-1 of every setting (default: %(default)s)")
    rep.add_argument("--steps", type=_steps, default=None, help="default: the experiment's own")
    rep.add_argument(
        "--out",
        default="results",
        help=f"directory of results.json, results.md, curves.png (the runs finished so far are kept in "
        f"{PARTIAL_RESULTS} until all are done)",
    )
    sweep_options(rep)
    rep.add_argument("--only", nargs="+", default=None, metavar="SETTING", help="run only these settings of the set")
    rep.set_defaults(func=cmd_reproduce)

    bench = sub.add_parser("benchmark", help="Triple-QA on the suite of CMDPs with ground truth, against the LP")
    bench.add_argument(
        "--split",
        choices=("all", *_choices(suite.SPLITS)),
        default="all",
        help=f"which part of the suite: all (the default) or one of {', '.join(suite.SPLITS)} (constants may be "
        "chosen on tune; heldout is only reported)",
    )
    bench.add_argument(
        "--steps", type=_steps, default=BENCHMARK_STEPS, help="steps of every run (default: %(default)s)"
    )
    bench.add_argument("--seeds", type=_seeds, default=5, help="seeds 0 .. N-1 of every case (default: %(default)s)")
    bench.add_argument("--cases", nargs="+", default=None, metavar="CASE", help="only these cases")
    bench.add_argument(
        "--out",
        default="results/benchmark",
        help="directory of results.json, results.md, benchmark.png (finished runs are kept in "
        f"{PARTIAL_RESULTS} until all are done)",
    )
    sweep_options(bench)
    bench.add_argument(
        "--strict", action="store_true", help="exit with status 1 when a tune or held-out case does not pass"
    )
    algo_options(bench)
    bench.set_defaults(func=cmd_benchmark)

    from sb3_tripleqa.lab import compare

    comp = sub.add_parser(
        "compare",
        help="TripleQA beside OptimisticQ, DifferentialQ, RVIQ (and, when named, CMDPPSRL, UCRLCMDP, CUCRL) and SB3's DQN, "
        "PPO, A2C (plain, Lagrangian, fixed penalty) on one env, budget and seeds",
    )
    comp.add_argument(
        "--env",
        default=compare.DEFAULT_ENV,
        help="a gymnasium id with info['cost'] and a cost_limit, or a case of the benchmark suite "
        "(default: %(default)s)",
    )
    comp.add_argument(
        "--cost-limit",
        dest="cost_limit",
        type=_finite_float,
        nargs="+",
        default=None,
        metavar="LIMIT",
        help="the limit in place of the env's: one value for every constraint, or one per constraint "
        "(default: the env's cost_limit)",
    )
    comp.add_argument("--steps", type=_steps, default=2_500_000, help="every method's budget (default: %(default)s)")
    comp.add_argument("--seeds", type=_seeds, default=5, help="seeds 0 .. N-1 of every method (default: %(default)s)")
    comp.add_argument(
        "--methods",
        nargs="+",
        choices=_choices(compare.METHODS),
        default=None,
        help="default: all (the fixed penalties where the env's model is known)",
    )
    comp.add_argument(
        "--eval-steps",
        dest="eval_steps",
        type=_eval_steps,
        default=50_000,
        help="steps of the long continuing run of each deployed policy (default: %(default)s)",
    )
    comp.add_argument(
        "--out",
        default="results/compare",
        help=f"directory of results.json, results.md, compare.png (finished runs are kept in "
        f"{PARTIAL_RESULTS} until all are done)",
    )
    sweep_options(comp)
    comp.set_defaults(func=cmd_compare)

    from sb3_tripleqa.lab.tuning import SPACES

    tune = sub.add_parser(
        "tune", help="an Optuna study of the learner's constants on the suite's tune part (the tune extra)"
    )
    tune.add_argument(
        "space", choices=_choices(SPACES), help="the setting and constants searched (sb3_tripleqa.lab.tuning.SPACES)"
    )
    tune.add_argument("--trials", type=_trials, default=20, help="trials of the study (default: %(default)s)")
    tune.add_argument(
        "--seeds", type=_seeds, default=3, help="seeds 0 .. N-1 of every case in each trial (default: %(default)s)"
    )
    tune.add_argument("--steps", type=_steps, default=1_000_000, help="steps of every run (default: %(default)s)")
    tune.add_argument(
        "--cases", nargs="+", default=None, metavar="CASE", help="cases of the tune part (default: the space's own)"
    )
    tune.add_argument(
        "--sampler-seed",
        dest="sampler_seed",
        type=_seed,
        default=0,
        help="the TPE sampler's seed: the same seed gives the same trials",
    )
    tune.add_argument(
        "--no-baseline",
        dest="no_baseline",
        action="store_true",
        help="do not run the space's defaults as the first trial",
    )
    tune.add_argument(
        "--storage", default=None, help="an Optuna storage URL to keep the study in, e.g. sqlite:///tune.db"
    )
    tune.add_argument(
        "--study-name",
        dest="study_name",
        default=None,
        help="the study's name (default: the space's); a stored study of that name is continued",
    )
    sweep_options(tune)
    tune.set_defaults(func=cmd_tune)

    solve = sub.add_parser("solve", help="the exact LP optimum of the grid world")
    solve.add_argument("--cost-limit", dest="cost_limit", type=_finite_float, default=COST_LIMIT, help="per agent")
    solve.add_argument(
        "--agents",
        type=_agents,
        default=1,
        help="robots without interaction; the team limit is N times --cost-limit (default: %(default)s)",
    )
    solve.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    solve.set_defaults(func=cmd_solve)
    return parser


#: Exit status of a command ended by Ctrl-C (SIGINT): 128 + 2, as a shell reports a process ended by that signal.
INTERRUPTED = 130

#: Exit status of a command ended by SIGTERM (``kill``, ``timeout``, ``docker stop``, systemd, batch schedulers):
#: 128 + 15, as a shell reports a process ended by that signal; otherwise it ends as on Ctrl-C.
TERMINATED = 143


@contextmanager
def _sigterm_as_ctrl_c() -> Iterator[Callable[[], bool]]:
    """
    For the block, SIGTERM does what Ctrl-C does: ``KeyboardInterrupt`` is raised in the main thread, so that a
    sweep ends its worker processes and keeps its finished runs, and a file being written is removed. The handler
    that was there before is put back at the end (``main`` may be called from Python code). Outside the main
    thread (where no handler can be set) nothing changes.

    :return: (as the block's value) whether a SIGTERM came
    """
    came: list[int] = []

    def on_sigterm(signum: int, frame: Any) -> None:
        came.append(signum)
        raise KeyboardInterrupt("SIGTERM")

    try:
        previous = signal.signal(signal.SIGTERM, on_sigterm)
    except ValueError:  # not the main thread
        yield lambda: False
        return
    try:
        yield lambda: bool(came)
    finally:  # a handler set outside Python (None) cannot be put back: the default then
        signal.signal(signal.SIGTERM, signal.SIG_DFL if previous is None else previous)


def main(argv: list[str] | None = None) -> int:
    """
    Entry point of the ``sb3-tripleqa`` console script and of ``python -m sb3_tripleqa``.

    Errors end a command with one line on stderr: a bad argument (also a Ray address where no cluster answers)
    with status 2, a failed run with status 1. Ctrl-C ends it with status :data:`INTERRUPTED` (130) and SIGTERM,
    handled the same way (the workers are ended, the finished runs kept), with :data:`TERMINATED` (143).

    :param argv: the arguments (default: the process's)
    :return: the exit status
    """
    parser = build_parser()
    args = parser.parse_args(argv)

    def error_line(text: str) -> None:
        print(f"{parser.prog} {args.command}: error: {' '.join(text.split())}", file=sys.stderr)

    with _sigterm_as_ctrl_c() as terminated:
        try:
            status = int(args.func(args) or 0)
        except UsageError as error:
            print(f"{parser.prog} {args.command}: error: {error}", file=sys.stderr)
            return 2
        except sweep.ClusterUnreachableError as error:  # --backend ray --address with no cluster there
            error_line(f"--address {getattr(args, 'address', None)}: {error}")
            return 2
        except (RunFailedError, sweep.JobError) as error:  # a JobError: of a command that does not say more (tune)
            error_line(str(error))
            return 1
        except KeyboardInterrupt:
            print("terminated (SIGTERM)" if terminated() else "interrupted", file=sys.stderr)
            status = INTERRUPTED
        if terminated() and status == INTERRUPTED:  # the command has said what it kept
            status = TERMINATED
    return status


if __name__ == "__main__":
    sys.exit(main())
