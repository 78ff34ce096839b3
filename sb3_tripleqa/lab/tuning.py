"""
Tuning the learner's constants with `Optuna <https://optuna.org>`_: one study per setting, whose objective is the
mean reward as a share of the exact optimum, subject to every seed keeping its cost limit.

A *space* (:class:`Space`; the named ones are :data:`SPACES`) is one setting of :class:`sb3_tripleqa.TripleQA`
(its fixed arguments, e.g. a frame-end treatment) and the constants a study searches (each a :class:`Dimension`:
a range, and how a value becomes an argument: as it is, or as an exponent of K). Each trial runs every case for
the seeds ``0 .. seeds - 1`` (:func:`sb3_tripleqa.lab.benchmark.run_suite`, through :func:`sb3_tripleqa.lab.sweep.run_jobs`:
processes of this machine or Ray tasks) and measures the runs as the benchmark does
(:func:`sb3_tripleqa.lab.benchmark.summarize`, running averages):

- **the objective** (maximized): the mean over the cases of the mean running reward over the seeds divided by the
  case's LP optimum;
- **the constraint**: the worst seed's running cost above its limit, over the cases and constraints, minus the
  benchmark's margin :data:`~sb3_tripleqa.lab.benchmark.COST_MARGIN`. A trial is feasible when it is <= 0: every seed
  of every case keeps its limit + 0.005. The sampler (TPE) is given it as Optuna's constraint, and an infeasible
  trial is never the best one (:func:`best_trial`).

The study's first trial is the space's defaults (the learner's own for ``"robust"``, release 0.1's for the frame-end
spaces), so that every other trial is measured against them. The sampler is seeded: the same ``sampler_seed`` gives
the same trials' parameters, and, the runs being seeded too, the same values, on every backend. A study continued
from its storage seeds its sampler from ``sampler_seed`` and the number of trials it has (:func:`continued_seed`), so
that it draws new trials rather than the first ones again.

Constants may be chosen on the suite's ``"tune"`` part only (:mod:`sb3_tripleqa.lab.suite`): a study refuses a
held-out or stress case. Report what a study chose with ``sb3-tripleqa benchmark --split heldout``.

Optuna is an optional extra (``pip install "sb3-tripleqa[tune]"``), imported only by :func:`tune`. The scripts
``benchmarks/tune_robust.py`` and ``benchmarks/tune_defaults.py`` and the command ``sb3-tripleqa tune`` run
studies and print them (:func:`progress_printer`, :func:`report`).
"""

from __future__ import annotations

import functools
import importlib
import math
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from sb3_tripleqa.common.optional import import_optional
from sb3_tripleqa.common.options import PAPER_SETTINGS, SCHEDULES
from sb3_tripleqa.lab.benchmark import COST_MARGIN, REWARD_SHARE, run_suite, summarize
from sb3_tripleqa.lab.suite import SuiteCase, case_by_name, suite_cases
from sb3_tripleqa.tripleqa.hyperparameters import DEFAULT_BONUS_SCALE, learner_default
from sb3_tripleqa.version import __version__

if TYPE_CHECKING:
    import optuna

__all__ = [
    "OPTUNA_INSTALL",
    "SPACES",
    "Dimension",
    "Space",
    "best_trial",
    "continued_seed",
    "get_space",
    "heading",
    "import_optuna",
    "progress_printer",
    "report",
    "study_records",
    "trial_figures",
    "trials_table",
    "tune",
    "tune_cases",
]

#: How to install the optional dependency of :func:`tune`.
OPTUNA_INSTALL = 'pip install "sb3-tripleqa[tune]"'


def import_optuna() -> Any:
    """
    Import Optuna, the optional dependency of :func:`tune`.

    :return: the ``optuna`` module
    :raises ImportError: when Optuna is not installed, saying how to install it
    """
    return import_optional("optuna", "tuning", OPTUNA_INSTALL)


# ------------------------------------------------------------------------------------------- spaces
@dataclass(frozen=True)
class Dimension:
    """
    One constant a study searches: a range of floats, and the keyword argument of :class:`~sb3_tripleqa.TripleQA`
    it sets.

    :param name: the trial's parameter name
    :param low: the lower end of the range
    :param high: the upper end of the range
    :param default: the value of the defaults' trial (the study's first)
    :param argument: the keyword argument of ``TripleQA`` it sets; ``None``: ``name``
    :param exponent: ``True``: the value is an exponent of K (the run's steps), the argument is ``K ** value``
    :param integer: round the argument to an integer (e.g. ``frame_length``)
    :param log: sample the value on a log scale (needs ``low > 0``)
    """

    name: str
    low: float
    high: float
    default: float
    argument: str | None = None
    exponent: bool = False
    integer: bool = False
    log: bool = False

    def __post_init__(self) -> None:
        if not (math.isfinite(self.low) and math.isfinite(self.high) and self.low < self.high):
            raise ValueError(f"Dimension {self.name!r}: low < high (finite) is needed, got {self.low}, {self.high}")
        if self.log and self.low <= 0:
            raise ValueError(f"Dimension {self.name!r}: log=True needs low > 0, got {self.low}")
        if not self.low <= self.default <= self.high:
            raise ValueError(f"Dimension {self.name!r}: default {self.default} is outside [{self.low}, {self.high}]")

    @property
    def keyword(self) -> str:
        """The keyword argument of ``TripleQA`` it sets."""
        return self.argument or self.name

    def value_at(self, value: float, steps: int) -> float | int:
        """
        The argument of ``TripleQA`` for a trial's value.

        :param value: the trial's value of this dimension
        :param steps: K, the run's steps
        :return: ``value``, or ``K ** value`` for an exponent; rounded for an integer
        """
        result = float(steps) ** value if self.exponent else float(value)
        return max(1, round(result)) if self.integer else result


@dataclass(frozen=True)
class Space:
    """
    A setting of :class:`~sb3_tripleqa.TripleQA` and the constants a study of it searches.

    :param name: its name (a key of :data:`SPACES` for the named ones)
    :param description: one line for the printed output
    :param dimensions: the constants searched
    :param fixed: keyword arguments of ``TripleQA`` common to every trial (the dimensions' arguments win)
    :param cases: the names of the cases a study runs by default; empty: the suite's whole tune part
    """

    name: str
    description: str
    dimensions: tuple[Dimension, ...]
    fixed: Mapping[str, Any] = field(default_factory=dict)
    cases: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        names = [d.name for d in self.dimensions]
        if not names or len(set(names)) != len(names):
            raise ValueError(f"Space {self.name!r}: needs one or more dimensions of distinct names, got {names}")

    def defaults(self) -> dict[str, float]:
        """The parameters of the defaults' trial."""
        return {d.name: d.default for d in self.dimensions}

    def arguments(self, params: Mapping[str, float], steps: int) -> dict[str, Any]:
        """
        The keyword arguments of ``TripleQA`` of a trial.

        :param params: the trial's parameters (every dimension's name)
        :param steps: K, the run's steps
        :return: the fixed arguments and the dimensions' ones
        """
        missing = [d.name for d in self.dimensions if d.name not in params]
        if missing:
            raise ValueError(f"the parameters of space {self.name!r} lack {missing}")
        return {**self.fixed, **{d.keyword: d.value_at(params[d.name], steps) for d in self.dimensions}}


def _preset_number(value: object) -> float:
    """
    A number of the learner's presets (:data:`~sb3_tripleqa.common.options.SCHEDULES`, ``PAPER_SETTINGS``, whose values
    are also names and ``None``), as a float.

    :param value: the preset's entry
    :return: it as a float
    :raises TypeError: for an entry that is not a number
    """
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TypeError(f"a dimension's default must be a number, got {value!r}")
    return float(value)


def _exponent(argument: str, low: float, high: float) -> Dimension:
    """A dimension of the exponent of K of a schedule's quantity; its default is the robust schedule's."""
    return Dimension(
        f"{argument}_exponent",
        low,
        high,
        _preset_number(SCHEDULES["robust"][argument]),
        argument=argument,
        exponent=True,
        integer=argument == "frame_length",
    )


#: Release 0.1's κ and ε (the defaults' trial of the frame-end spaces) and their ranges (ε >= 0: ``TripleQA``
#: refuses a negative one).
_KAPPA = Dimension("bonus_scale", 0.002, 0.05, _preset_number(PAPER_SETTINGS["bonus_scale"]), log=True)
_EPSILON = Dimension("tightness", 0.0, 0.2, _preset_number(PAPER_SETTINGS["tightness"]))


def _frame_space(frame_end: str, what: str, *extra: Dimension) -> Space:
    return Space(
        f"frame-{frame_end}",
        f"frame_end={frame_end!r} ({what}) with release 0.1's other settings, on the grid world",
        (_KAPPA, _EPSILON, *extra),
        {**PAPER_SETTINGS, "frame_end": frame_end},
        ("grid",),
    )


#: The named spaces. ``"robust"``: the constants of the defaults (the robust schedule's exponents of K, the
#: exploration, the bonus scale κ; ε adaptive), on the suite's whole tune part; an explicit ``frame_length`` skips
#: the schedule's floor of ``S·A / 8`` steps, which binds on no tune case for K >= 520,000 (Taxi's 3,000 pairs).
#: ``"frame-*"``: a frame-end treatment (:data:`sb3_tripleqa.common.core.FRAME_END_MODES`) with release 0.1's other
#: settings (:data:`~sb3_tripleqa.common.options.PAPER_SETTINGS`: κ, ε and, for ``"bonus"``, the frame bonus), on
#: the grid world, the question of ``benchmarks/tune_defaults.py``.
SPACES: dict[str, Space] = {
    "robust": Space(
        "robust",
        "the defaults' constants (robust schedule, exploration, κ; ε auto), on the suite's tune part",
        (
            Dimension("exploration", 0.002, 0.05, 0.01, log=True),
            _exponent("eta", 0.05, 1 / 6),
            _exponent("frame_length", 0.35, 0.6),
            _exponent("horizon", 1 / 6, 0.3),
            _exponent("initial_value", 0.1, 0.25),
            # the defaults' κ: uncut (K >= χ S A) on every tune case from K = 165,000 (Taxi's 3,000 pairs)
            Dimension("bonus_scale", 0.0, 0.02, DEFAULT_BONUS_SCALE),
        ),
    ),
    "frame-sync": _frame_space("sync", "release 0.1's default"),
    "frame-none": _frame_space("none", "tables kept, only Z updated"),
    "frame-reset": _frame_space("reset", "Algorithm 1"),
    "frame-bonus": _frame_space(
        "bonus", "Algorithm 2", Dimension("frame_bonus", 0.1, 4.0, learner_default("frame_bonus"), log=True)
    ),
}


def get_space(space: str | Space) -> Space:
    """
    A space by name (a key of :data:`SPACES`), or the space itself.

    :param space: the name or the space
    :return: the space
    :raises ValueError: for an unknown name
    """
    if isinstance(space, Space):
        return space
    if space not in SPACES:
        raise ValueError(f"space must be one of {sorted(SPACES)} or a Space, got {space!r}")
    return SPACES[space]


def tune_cases(cases: Sequence[str | SuiteCase] | None = None) -> list[SuiteCase]:
    """
    The cases of a study: cases of the suite's ``"tune"`` part, on which the learner's constants may be chosen.

    :param cases: names of cases of the suite (or its cases); ``None`` or empty: the whole tune part
    :return: the cases
    :raises ValueError: for an unknown case, a case named twice, or a case of another part (held-out cases are
        for reporting what was chosen: choosing on them would make the report meaningless)
    """
    if not cases:
        return suite_cases("tune")
    if isinstance(cases, (str, SuiteCase)):
        cases = [cases]
    resolved = []
    for case in cases:
        known = case_by_name(case.name if isinstance(case, SuiteCase) else case)
        if isinstance(case, SuiteCase) and case != known:
            raise ValueError(f"case {case.name!r} is not the suite's case of that name: pass its name")
        resolved.append(known)
    names = [c.name for c in resolved]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ValueError(f"cases names {twice} more than once: give each case once")
    other = [f"{c.name} ({c.split})" for c in resolved if c.split != "tune"]
    if other:
        raise ValueError(
            f"a study chooses constants on the suite's 'tune' part only, and {', '.join(other)} is not in it: drop "
            f"it (report the chosen constants on it with sb3-tripleqa benchmark --split heldout); the tune part: "
            f"{[c.name for c in suite_cases('tune')]}"
        )
    return resolved


# ------------------------------------------------------------------------------------------- trials
def trial_figures(records: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """
    What a trial stores (as user attributes) from its runs, measured as :func:`sb3_tripleqa.lab.benchmark.summarize`
    does.

    :param records: the runs' records (:func:`sb3_tripleqa.lab.benchmark.run_case`)
    :return: ``reward_share`` (the objective: the mean over cases of the mean running reward over seeds / the LP
        optimum), ``min_share`` (the lowest case's), ``worst_excess`` (the worst seed's running cost above its
        limit, over cases and constraints), ``constraint`` (``worst_excess - COST_MARGIN``: feasible when <= 0),
        ``feasible``, ``passing`` (cases that keep the limit and reach 90% of the optimum), ``n_cases``, ``runs``,
        and ``cases``: per case, its ``reward_share`` and ``worst_excess``
    """
    if not records:
        raise ValueError("records must hold one or more runs")
    rows = summarize(records)
    shares = [row["reward_share"] for row in rows]
    worst = max(row["worst_excess"] for row in rows)
    return {
        "reward_share": float(np.mean(shares)),
        "min_share": float(min(shares)),
        "worst_excess": float(worst),
        "constraint": float(worst - COST_MARGIN),
        "feasible": bool(worst - COST_MARGIN <= 0.0),
        "passing": sum(bool(row["keeps_limit"] and row["near_optimum"]) for row in rows),
        "n_cases": len(rows),
        "runs": len(records),
        "cases": {
            row["case"]: {"reward_share": row["reward_share"], "worst_excess": row["worst_excess"]} for row in rows
        },
    }


def best_trial(study: optuna.Study) -> optuna.trial.FrozenTrial:
    """
    The best feasible trial of a study of :func:`tune`: the highest objective among the finished trials whose
    every seed kept its limit (the first of equal ones). It does not rely on the Optuna version's ``best_trial``.

    :param study: the study
    :return: the trial
    :raises ValueError: when no finished trial is feasible
    """
    feasible = [t for t in _finished(study) if t.user_attrs.get("feasible") is True]
    if not feasible:
        raise ValueError(
            f"no feasible trial in study {study.study_name!r}: every finished trial had a seed above its limit + "
            f"{COST_MARGIN} (or none finished); run more trials or a space nearer the defaults"
        )
    return max(feasible, key=lambda t: (t.value, -t.number))


def _finished(study: optuna.Study) -> list[optuna.trial.FrozenTrial]:
    complete = importlib.import_module("optuna").trial.TrialState.COMPLETE
    return [t for t in study.get_trials(deepcopy=False) if t.state == complete]


def _json_value(value: Any) -> Any:
    """A TripleQA argument as a JSON value (Optuna's storages keep user attributes as JSON)."""
    if isinstance(value, (np.generic,)):
        return value.item()
    return value


# --------------------------------------------------------------------------------------------- study
#: What a study records of itself (its user attributes), so that one continued from a storage runs the same runs.
_STUDY_KEYS = ("space", "dimensions", "fixed", "cases", "seeds", "steps")


def _check_count(value: Any, name: str, low: int = 1) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")


#: The largest seed of the sampler (numpy's seeds are below 2**32).
MAX_SEED = 2**32 - 1


def continued_seed(sampler_seed: int, n_trials: int) -> int:
    """
    The seed of the sampler of a study that already has ``n_trials`` trials: ``sampler_seed`` itself for a new study
    (the same seed gives the same trials), else one drawn from ``(sampler_seed, n_trials)`` (NumPy's
    ``SeedSequence``). A sampler rebuilt with the study's first seed would replay the first trials' draws (its random
    startup trials are drawn from its seed alone); this seed is new at each continuation and still determined by the
    stored study.

    :param sampler_seed: the study's seed (``tune``'s ``sampler_seed``)
    :param n_trials: the trials the study has (of any state)
    :return: a seed from 0 to 2**32 - 1
    """
    if n_trials == 0:
        return int(sampler_seed)
    return int(np.random.SeedSequence([int(sampler_seed), int(n_trials)]).generate_state(1)[0])


def _sampler(optuna: Any, seed: int, startup_trials: int, constraints_func: Callable | None) -> Any:
    experimental = getattr(optuna.exceptions, "ExperimentalWarning", Warning)
    with warnings.catch_warnings():  # multivariate TPE and (before Optuna 5) its constraints are marked experimental
        warnings.simplefilter("ignore", experimental)
        kwargs = {} if constraints_func is None else {"constraints_func": constraints_func}
        return optuna.samplers.TPESampler(seed=seed, n_startup_trials=startup_trials, multivariate=True, **kwargs)


def _trials_set_constraints(optuna: Any) -> bool:
    """Whether a trial records its constraint itself (Optuna >= 5), else the sampler's ``constraints_func`` does."""
    return hasattr(optuna.trial.Trial, "set_constraint")


def _constraint_of(trial: Any) -> tuple[float]:
    """The constraint of a finished trial for Optuna before 5 (``TPESampler(constraints_func=...)``)."""
    return (float(trial.user_attrs.get("constraint", math.inf)),)


def tune(
    space: str | Space,
    n_trials: int,
    *,
    cases: Sequence[str | SuiteCase] | None = None,
    seeds: int = 3,
    steps: int = 1_000_000,
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    sampler_seed: int = 0,
    startup_trials: int = 4,
    baseline: bool = True,
    storage: str | None = None,
    study_name: str | None = None,
    on_trial: Callable[[optuna.Study, optuna.trial.FrozenTrial], None] | None = None,
) -> optuna.Study:
    """
    Run a study of a space's constants (see the module's documentation): ``n_trials`` trials, each running every
    case for ``seeds`` seeds of ``steps`` steps, one trial after the other, the runs of a trial in parallel.

    :param space: a name of :data:`SPACES` or a :class:`Space`
    :param n_trials: the trials to run (a study continued from ``storage``: run this many more)
    :param cases: names of cases of the suite's tune part (or its cases); ``None``: the space's own (``"robust"``:
        the whole tune part; the frame-end spaces: the grid world)
    :param seeds: seeds per case, ``0 .. seeds - 1`` (the same for every trial)
    :param steps: K of every run (the exponents of K are taken of it)
    :param backend: ``"local"`` or ``"ray"`` (:data:`sb3_tripleqa.lab.sweep.BACKENDS`); Ray is started (or connected)
        once for the study
    :param workers: processes (Ray: CPUs; see :func:`sb3_tripleqa.lab.sweep.run_jobs`); default: one per core
    :param address: the Ray cluster's address (``backend="ray"`` only); ``None``: Ray on this machine
    :param sampler_seed: the seed of the TPE sampler (0 to 2**32 - 1): the same seed gives the same trials; a study
        continued from ``storage`` seeds its sampler with :func:`continued_seed` (new trials, not the first ones again)
    :param startup_trials: trials sampled at random before TPE models the results (the defaults' trial counts)
    :param baseline: run the space's defaults (:meth:`Space.defaults`) as the first trial of a new study
    :param storage: an Optuna storage URL (e.g. ``"sqlite:///tune.db"``) to keep the study in; ``None``: in memory
    :param study_name: the study's name; ``None``: the space's. An existing study of that name in ``storage`` is
        continued, and must be of the same space, cases, seeds and steps
    :param on_trial: called as ``on_trial(study, trial)`` after each trial (e.g. :func:`progress_printer`'s)
    :return: the study; its best feasible trial is :func:`best_trial`
    :raises ImportError: without Optuna (or Ray for ``backend="ray"``), saying how to install it
    :raises ValueError: for a held-out or unknown case, a bad count, an unknown space or backend, a storage that
        cannot be opened, or a stored study of other runs
    :raises sb3_tripleqa.lab.sweep.JobError: when a run fails (it names the case and the seed)
    """
    from sb3_tripleqa.lab.sweep import check_backend, check_workers, session

    optuna_module = import_optuna()  # the module, imported on use (the name optuna is for annotations)
    space = get_space(space)
    chosen = tune_cases(space.cases if cases is None else cases)
    _check_count(n_trials, "n_trials")
    _check_count(seeds, "seeds")
    _check_count(steps, "steps", 2)
    _check_count(startup_trials, "startup_trials", 0)
    if (
        isinstance(sampler_seed, bool)
        or not isinstance(sampler_seed, (int, np.integer))
        or not 0 <= sampler_seed <= MAX_SEED
    ):
        raise ValueError(f"sampler_seed must be an integer from 0 to 2**32 - 1, got {sampler_seed!r}")
    check_backend(backend, address)
    check_workers(workers)
    attrs = {
        "space": space.name,
        "dimensions": [d.name for d in space.dimensions],
        "fixed": {k: _json_value(v) for k, v in space.fixed.items()},
        "cases": [c.name for c in chosen],
        "seeds": int(seeds),
        "steps": int(steps),
    }
    set_constraint = _trials_set_constraints(optuna_module)
    sampler = _sampler(
        optuna_module, int(sampler_seed), int(startup_trials), None if set_constraint else _constraint_of
    )
    try:
        study = optuna_module.create_study(
            storage=storage,
            study_name=study_name or space.name,
            direction="maximize",
            sampler=sampler,
            load_if_exists=storage is not None,
        )
    except Exception as error:  # SQLAlchemy's errors, a missing database driver: one line
        text = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise ValueError(f"cannot open the study's storage {storage!r}: {text}") from error
    if study.trials:  # continued: a seed of its own, so that the sampler does not replay the first trials' draws
        study.sampler = _sampler(
            optuna_module,
            continued_seed(int(sampler_seed), len(study.trials)),
            int(startup_trials),
            None if set_constraint else _constraint_of,
        )
        stored = {key: study.user_attrs.get(key) for key in _STUDY_KEYS}
        changed = [f"{key} {stored[key]!r} (now {attrs[key]!r})" for key in _STUDY_KEYS if stored[key] != attrs[key]]
        if changed:
            raise ValueError(
                f"study {study.study_name!r} in {storage} ran other runs: {'; '.join(changed)}; give "
                "another study_name, or the stored study's settings"
            )
    else:
        for key, value in {
            **attrs,
            "version": __version__,
            "sampler_seed": int(sampler_seed),
            "description": space.description,
            "defaults": space.defaults(),
        }.items():
            study.set_user_attr(key, value)
        if baseline:
            study.enqueue_trial(space.defaults())
    for case in chosen:  # the exact optima, once, before any trial (and before the workers start)
        case.ground_truth()

    def objective(trial: optuna.Trial) -> float:
        params = {d.name: trial.suggest_float(d.name, d.low, d.high, log=d.log) for d in space.dimensions}
        algo = space.arguments(params, steps)
        start = time.perf_counter()
        records = run_suite(chosen, seeds, steps, algo=algo, workers=workers, backend=backend, address=address)
        figures = trial_figures(records)
        for key, value in figures.items():
            trial.set_user_attr(key, value)
        trial.set_user_attr("arguments", {k: _json_value(v) for k, v in algo.items()})
        trial.set_user_attr("wall_s", time.perf_counter() - start)
        if set_constraint:
            trial.set_constraint("excess", figures["constraint"])
        return figures["reward_share"]

    callbacks = [on_trial] if on_trial is not None else None
    with session(backend, workers=workers, address=address):  # Ray: started or connected once for every trial
        study.optimize(objective, n_trials=n_trials, callbacks=callbacks)
    return study


# ------------------------------------------------------------------------------------------ printing
def _header(names: Sequence[str]) -> str:
    params = " ".join(f"{n:>{max(len(n), 8)}}" for n in names)
    return f"{'trial':>5} {params} | {'R/LP':>6} {'min':>6} {'worst exc':>9} {'pass':>5} {'feasible':>8} {'s':>5}"


def _row(trial: Any, names: Sequence[str]) -> str:
    params = " ".join(f"{trial.params.get(n, math.nan):>{max(len(n), 8)}.4g}" for n in names)
    a = trial.user_attrs
    if "reward_share" not in a:
        return f"{trial.number:>5} {params} | {trial.state.name.lower()}"
    feasible = "yes" if a["feasible"] else "NO"
    return (
        f"{trial.number:>5} {params} | {a['reward_share']:>6.3f} {a['min_share']:>6.3f} {a['worst_excess']:>+9.4f} "
        f"{a['passing']:>2}/{a['n_cases']:<2} {feasible:>8} {a['wall_s']:>5.0f}"
    )


def _names(study: optuna.Study) -> list[str]:
    names = study.user_attrs.get("dimensions")
    if names:
        return list(names)
    return sorted({n for t in study.get_trials(deepcopy=False) for n in t.params})


def heading(study: optuna.Study) -> str:
    """
    The lines that open a study's output: its space, its runs and what its objective and constraint are.

    :param study: a study of :func:`tune`
    :return: the text
    """
    a = study.user_attrs
    cases = a.get("cases", [])
    description = a.get("description")
    return "\n".join(
        [
            f"study {study.study_name!r} of space {a.get('space')!r}" + (f": {description}" if description else ""),
            f"{len(cases)} tune case(s) × {a.get('seeds')} seed(s) × {a.get('steps', 0):,} steps per trial; TPE sampler "
            f"seed {a.get('sampler_seed')}; cases: {', '.join(cases)}",
            f"objective: the mean running reward / LP optimum over the cases and seeds (R/LP; min: the lowest case's), "
            f"subject to every seed's running cost <= limit + {COST_MARGIN} (worst exc: the worst seed's cost − limit; "
            f"pass: cases that keep it and reach {REWARD_SHARE:.0%} of the optimum)",
        ]
    )


def progress_printer(print_fn: Callable[[str], None] | None = None) -> Callable[[Any, Any], None]:
    """
    A callback for :func:`tune`'s ``on_trial`` that prints the study's heading and the table's header before the
    first trial's row, then a row per finished trial.

    :param print_fn: where the lines go; ``None``: standard output, flushed after each line
    :return: the callback
    """
    emit = print_fn or functools.partial(print, flush=True)
    printed = False

    def on_trial(study: Any, trial: Any) -> None:
        nonlocal printed
        names = _names(study)
        if not printed:
            emit(heading(study) + "\n\n" + _header(names))
            printed = True
        emit(_row(trial, names))

    return on_trial


def trials_table(study: optuna.Study) -> str:
    """
    Every trial of a study as a table: its parameters, objective (R/LP), lowest case's share, worst excess over
    the limit, cases passing, feasibility and wall time.

    :param study: a study of :func:`tune`
    :return: the table's text
    """
    names = _names(study)
    return "\n".join([_header(names), *(_row(t, names) for t in study.get_trials(deepcopy=False))])


def study_records(study: optuna.Study) -> list[dict[str, Any]]:
    """
    Every trial of a study as a JSON-ready record (for a file beside the printed output).

    :param study: a study of :func:`tune`
    :return: per trial: number, state, params, value, and its user attributes (:func:`trial_figures`, the
        ``TripleQA`` arguments, wall time)
    """
    return [
        {"number": t.number, "state": t.state.name, "params": dict(t.params), "value": t.value, **t.user_attrs}
        for t in study.get_trials(deepcopy=False)
    ]


def _arguments_text(arguments: Mapping[str, Any]) -> str:
    return ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v!r}" for k, v in arguments.items())


def report(study: optuna.Study) -> str:
    """
    The end of a study's output: its best feasible trial (parameters, ``TripleQA`` arguments, cases that do not
    pass) beside the defaults' trial, or why there is none.

    :param study: a study of :func:`tune`
    :return: the text
    """
    finished = _finished(study)
    feasible = [t for t in finished if t.user_attrs.get("feasible") is True]
    lines = [f"{len(finished)} trial(s) finished, {len(feasible)} feasible"]
    try:
        best = best_trial(study)
    except ValueError as error:
        lines.append(str(error))
        if finished:
            least = min(finished, key=lambda t: t.user_attrs.get("worst_excess", math.inf))
            lines.append(
                f"the least excess: trial {least.number}, {least.user_attrs.get('worst_excess', math.nan):+.4f}"
            )
        return "\n".join(lines)
    a = best.user_attrs
    steps = study.user_attrs.get("steps", 0)
    lines += [
        f"best feasible trial: {best.number}: R/LP {a['reward_share']:.4f} (lowest case {a['min_share']:.3f}), "
        f"worst excess {a['worst_excess']:+.4f}, {a['passing']}/{a['n_cases']} cases pass",
        "  params: " + ", ".join(f"{k}={v:.4g}" for k, v in best.params.items()),
        f"  TripleQA arguments at K = {steps:,}: {_arguments_text(a['arguments'])}",
    ]
    failing = [
        f"{name} ({c['reward_share']:.3f}, {c['worst_excess']:+.4f})"
        for name, c in a["cases"].items()
        if not (c["reward_share"] >= REWARD_SHARE and c["worst_excess"] <= COST_MARGIN)
    ]
    lines.append(f"  cases that do not pass (R/LP, worst excess): {', '.join(failing) or '-'}")
    defaults = study.user_attrs.get("defaults")
    baseline = next((t for t in finished if defaults is not None and t.params == defaults), None)
    if baseline is not None and baseline.number != best.number:
        b = baseline.user_attrs
        lines.append(
            f"the defaults' trial {baseline.number}: R/LP {b['reward_share']:.4f}, worst excess "
            f"{b['worst_excess']:+.4f}, {'feasible' if b['feasible'] else 'INFEASIBLE'}"
        )
    elif baseline is not None:
        lines.append("  (the defaults' trial itself)")
    lines.append("chosen on the tune part: report it on the held-out part (sb3-tripleqa benchmark --split heldout)")
    return "\n".join(lines)
