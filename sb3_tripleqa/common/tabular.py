"""
The tabular machinery every algorithm of the package shares, as SB3's ``OffPolicyAlgorithm`` is under DQN:
:class:`TabularAlgorithm` holds the settings (declared once, :mod:`sb3_tripleqa.common.hyperparameters`) and their
checks, the setup of the policy's tables, the reading of the signals (:mod:`sb3_tripleqa.common.signals`), both
learning loops (the compiled one, :mod:`sb3_tripleqa.common.compiled`, and the per-step one over a VecEnv), save and
the safe load (:mod:`sb3_tripleqa.common.loading`), and the figures and the logging. An algorithm is a subclass that
declares its hyperparameters and gives its rule: :class:`sb3_tripleqa.TripleQA` (the schedule and the rule of the
paper, with its departures), :class:`sb3_tripleqa.OptimisticQ` (Triple-QA's rule with the queue off).
"""

from __future__ import annotations

import inspect
import numbers
import sys
import time
import warnings
from collections.abc import Callable
from typing import Any, ClassVar, TypeVar, cast

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import is_wrapped
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback
from stable_baselines3.common.utils import safe_mean
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.patch_gym import _patch_env

from sb3_tripleqa.common import core
from sb3_tripleqa.common.callbacks import advance_callbacks, compiled_callback_reason, steps_to_next_call
from sb3_tripleqa.common.compiled import WorldRunner, find_compiled_world
from sb3_tripleqa.common.contract import CompiledWorld
from sb3_tripleqa.common.hyperparameters import Hyperparameter, param_docs, signature_parameters
from sb3_tripleqa.common.loading import SaveLoadMixin, impossible_file
from sb3_tripleqa.common.options import MAX_STEPS
from sb3_tripleqa.common.policies import (
    DEFAULT_MEMORY_BUDGET,
    MultiAgentTabularPolicy,
    TabularPolicy,
    _format_bytes,
    observation_states,
)
from sb3_tripleqa.common.signals import EXPLAIN_ENV_API_ERRORS, SignalsMixin, TabularVecEnv
from sb3_tripleqa.common.validators import check_bounds, check_integer, check_seed

SelfTabularAlgorithm = TypeVar("SelfTabularAlgorithm", bound="TabularAlgorithm")

#: How far the running average cost may exceed the limit before ``learn()`` warns: this much in the cost's own
#: units, or this share of the limit for limits above 1 (the margin of "keeps the limit" in
#: :mod:`sb3_tripleqa.lab.benchmark`, whose costs are on [0, 1]); but never more than
#: :data:`LIMIT_RELATIVE_TOLERANCE` of the limit's distance from the cost's lower bound, so that a small limit is
#: held to a margin of its own size.
LIMIT_TOLERANCE = 0.005

#: See :data:`LIMIT_TOLERANCE`: with costs on [0, 1], a limit of 0.004 may be exceeded by 0.0002 at most.
LIMIT_RELATIVE_TOLERANCE = 0.05

#: The settings whose values the first ``learn()`` records and an assignment may not change (:meth:`__setattr__`).
_RECORDED_BOUNDS = ("reward_bounds", "cost_bounds")


def _limit_tolerances(cost_limit: np.ndarray, cost_bounds: np.ndarray) -> np.ndarray:
    """
    How far each running average cost may exceed its limit before the run counts as over it
    (:data:`LIMIT_TOLERANCE`, :data:`LIMIT_RELATIVE_TOLERANCE`).

    :param cost_limit: the limits, shape (m,)
    :param cost_bounds: the costs' bounds, shape (m, 2)
    :return: the tolerances, shape (m,), in the cost's units
    """
    limit = np.asarray(cost_limit, dtype=np.float64)
    headroom = np.maximum(limit - np.asarray(cost_bounds, dtype=np.float64)[:, 0], 0.0)
    return np.minimum(LIMIT_TOLERANCE * np.maximum(1.0, np.abs(limit)), LIMIT_RELATIVE_TOLERANCE * headroom)


#: Spawn keys of the learner's generators: from ``seed`` SB3 seeds the environments (``env.seed(seed)``,
#: ``seed + i`` for the i-th of a VecEnv), so the learner's own streams must differ from every env's; with
#: ``default_rng(seed)`` the learner's exploration and tie-break uniforms were the env's transition uniforms,
#: shifted by one step.
LEARNER_STREAM = 2
PREDICT_STREAM = 1


class ConstraintViolationWarning(UserWarning):
    """
    ``learn()`` ended with the running average cost, or the cost of the last tenth of the run, above the limit.

    Its message has two lines: the first limit broken and the count of the others, and where the rest is:
    :meth:`TripleQA.limit_breaches` gives every limit broken as a sentence, :meth:`TripleQA.constraint_figures` the
    figures (the reward, Z/η). What to check: that the limit is feasible (:func:`sb3_tripleqa.solve_cmdp` on the
    model). Near the least achievable cost a limit needs a large multiplier and leaves little room: the cost spent
    while Z/η climbs to the multiplier (an excess of about ηλ* K^β / 2, in steps × normalized cost) must be paid
    back under the limit, and exploring costs part of that room. More steps help (or ``total_steps=`` the whole run
    when learning in chunks), and so does a smaller η (``eta=1``: Z/η climbs faster); a smaller ``exploration`` does
    not: it leaves the estimates of abandoned actions stale and the cost ends further over the limit
    (``benchmarks/near_least_cost.py``; ``exploration=0`` can break the limit far more).
    """


def _declared_table_rows(env: VecEnv) -> int | None:
    """The ``table_rows`` of a hashed table a wrapper of the environment declares (``PerAgentWrapper(table_rows=R)``)."""
    try:
        rows = env.get_attr("table_rows")[0]
    except (AttributeError, IndexError):
        return None
    return int(rows) if isinstance(rows, (int, np.integer)) and not isinstance(rows, (bool, np.bool_)) else None


def _declared_memory_budget(env: VecEnv) -> float | None:
    """The ``memory_budget`` a wrapper of the environment declares (``JointSpaceWrapper``, ``PerAgentWrapper``)."""
    try:
        budget = env.get_attr("memory_budget")[0]
    except (AttributeError, IndexError):
        return None
    return float(budget) if isinstance(budget, (int, float, np.integer, np.floating)) else None


#: The constructor's parameters before the hyperparameters, and SB3's after them.
_POLICY_AND_ENV = [
    inspect.Parameter("policy", inspect.Parameter.POSITIONAL_OR_KEYWORD, annotation="str | type[TabularPolicy]"),
    inspect.Parameter("env", inspect.Parameter.POSITIONAL_OR_KEYWORD, annotation="GymEnv | str | None"),
]
_SB3_ARGUMENTS = tuple(
    Hyperparameter(name, default, annotation, doc)
    for name, default, annotation, doc in (
        ("policy_kwargs", None, "dict[str, Any] | None", "additional arguments to be passed to the policy on creation"),
        ("stats_window_size", 100, "int", "Window size for the rollout logging (episodes, when the env has any)"),
        ("tensorboard_log", None, "str | None", "the log location for tensorboard (if None, no logging)"),
        ("verbose", 0, "int", "Verbosity level: 0 for no output, 1 for info messages, 2 for debug messages"),
        ("seed", None, "int | None", "Seed for the pseudo random generators: ``None`` or an integer in [0, 2**32)"),
        ("device", "cpu", "str", 'Only ``"cpu"`` (or ``"auto"``, which means the CPU): the tables are numpy-backed'),
        (
            "monitor_wrapper",
            False,
            "bool",
            "Wrap the env in a ``Monitor`` (off by default: a continuing task has no episodes, and ``Monitor`` would "
            "keep every reward of an unending episode in memory)",
        ),
        ("_init_setup_model", True, "bool", "Whether or not to build the policy on creation"),
    )
)


class TabularAlgorithm(SignalsMixin, SaveLoadMixin, BaseAlgorithm):
    """
    The base of the package's tabular learners of long-run average reward and cost (see the module's docstring).

    A subclass declares ``hyperparameters`` (:class:`~sb3_tripleqa.common.hyperparameters.Hyperparameter`), which
    give its constructor's signature (``policy``, ``env``, the hyperparameters in their order, then SB3's
    ``policy_kwargs`` ... ``_init_setup_model``) and the ``:param:`` entries of its docstring; ``fixed_settings``,
    the settings it fixes (attributes set without being parameters); and implements :meth:`_fix_schedule` (what the
    first ``learn()`` derives from its steps) and :meth:`rule` (the compiled rule the loops run).
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "TabularPolicy": TabularPolicy,
        "MultiAgentTabularPolicy": MultiAgentTabularPolicy,
    }
    policy: TabularPolicy
    #: The algorithm's hyperparameters, in the constructor's order.
    hyperparameters: ClassVar[tuple[Hyperparameter, ...]] = ()
    #: Settings the algorithm fixes: set as attributes, not parameters of the constructor.
    fixed_settings: ClassVar[dict[str, Any]] = {}
    #: The signature of the constructor (``inspect.signature(cls)``), from ``hyperparameters``.
    __signature__: ClassVar[inspect.Signature]
    _hyperparameter_signature: ClassVar[inspect.Signature]
    #: How far under the limit the learner aims (``safety_margin``); 0 for a learner that does not declare it.
    safety_margin: float = 0.0
    # The settings every tabular learner has, as the checks leave them (the declarations give their values).
    cost_limit: Any  # a float or a sequence as given; float64 (m,) once checked
    reward_bounds: Any  # a pair as given; float64 (2,) once checked
    cost_bounds: Any  # pairs as given; float64 (m, 2) once checked
    cost_key: str
    loop: str
    schedule: str
    eta: float | None
    n_constraints: int
    schedule_fixed: bool
    #: Every setting's declaration: the hyperparameters, and those of the fixed settings (from a parent's).
    _settings: ClassVar[tuple[Hyperparameter, ...]] = ()

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        inherited = {d.name: d for base in reversed(cls.__mro__) for d in getattr(base, "_settings", ())}
        cls._settings = (*cls.hyperparameters, *(inherited[name] for name in cls.fixed_settings if name in inherited))
        cls._hyperparameter_signature = inspect.Signature(
            [*_POLICY_AND_ENV, *signature_parameters((*cls.hyperparameters, *_SB3_ARGUMENTS))]
        )
        # the nearest constructor of a subclass's own (a user's subclass with an __init__), else the declarations'
        init = next(klass.__dict__["__init__"] for klass in cls.__mro__ if "__init__" in klass.__dict__)
        if init is TabularAlgorithm.__init__:
            cls.__signature__ = cls._hyperparameter_signature
        else:
            own = inspect.signature(init)
            cls.__signature__ = own.replace(parameters=list(own.parameters.values())[1:])
        if cls.__doc__ and "hyperparameters" in vars(cls):
            cls.__doc__ = f"{cls.__doc__.rstrip()}\n{param_docs((*cls.hyperparameters, *_SB3_ARGUMENTS))}\n    "

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        name = type(self).__name__
        try:
            bound = self._hyperparameter_signature.bind(*args, **kwargs)
        except TypeError as error:
            raise TypeError(f"{name}(): {error}") from None
        bound.apply_defaults()
        values = dict(bound.arguments)
        policy, env = values["policy"], values["env"]
        device, seed, init_setup = values["device"], check_seed(values["seed"]), values["_init_setup_model"]
        if str(device) not in ("cpu", "auto"):
            raise ValueError(f"{name} keeps its tables on the CPU; got device={device!r}. Use device='cpu'.")
        if isinstance(env, str):
            env = gym.make(env)  # SB3 would ask for render_mode="rgb_array", which tabular envs need not have
        super().__init__(
            policy,
            env,
            learning_rate=0.0,
            policy_kwargs=values["policy_kwargs"],
            stats_window_size=values["stats_window_size"],
            tensorboard_log=values["tensorboard_log"],
            verbose=values["verbose"],
            device="cpu",
            support_multi_env=True,
            monitor_wrapper=values["monitor_wrapper"],
            seed=seed,
            supported_action_spaces=None,  # the policy checks the spaces, with a message that names the wrappers
        )
        for declaration in self.hyperparameters:
            setattr(self, declaration.name, values[declaration.name])
        for setting, value in self.fixed_settings.items():
            setattr(self, setting, value)
        #: In ``load()`` (no model set up yet), a limit the env does not state is the file's: not an error here.
        self._file_gives_cost_limit = values.get("cost_limit") is None and not init_setup
        #: Whether the schedule (H, η, χ, ι, frame length) has been fixed by a first ``learn()``.
        self.schedule_fixed = False
        #: What the first ``learn()`` fixed (the ``record`` keys of the declarations), to refuse a change.
        self._fixed_schedule: dict[str, Any] | None = None
        #: The rule of the current ``learn()`` (:meth:`rule`).
        self._rule: core.Rule | None = None
        self._check_settings()
        self.__dict__.pop("_file_gives_cost_limit", None)
        #: The loop the last ``learn()`` ran: ``"compiled"`` or ``"per-step"`` (``None`` before the first); ``loop``
        #: is what was asked (``"auto"``).
        self.last_loop: str | None = None
        #: Why the last ``learn()`` did not run the compiled loop (``""`` when it did).
        self.last_loop_reason = ""
        #: For a learner that needs no cost (``requires_cost`` False): whether the steps carry ``info[cost_key]``,
        #: as the first step read told (``None``: no step read yet). Every later step must tell the same.
        self._cost_present: bool | None = None
        #: The figures logged at each frame end and log point: a dict of lists.
        self.constraint_history: dict[str, list] = {}
        self._rng = np.random.default_rng(None if seed is None else [seed, LEARNER_STREAM])
        self._predict_rng = np.random.default_rng(None if seed is None else [seed, PREDICT_STREAM])
        if init_setup:
            self._setup_model()

    # ------------------------------------------------------------------ settings
    @classmethod
    def changeable_settings(cls) -> frozenset[str]:
        """The settings that ``load(path, name=value)`` applies after the file is checked as saved."""
        return frozenset(d.name for d in cls.hyperparameters if d.changeable)

    def __setattr__(self, name: str, value: Any) -> None:
        """
        ``reward_bounds`` and ``cost_bounds`` of a model whose first ``learn()`` recorded them are refused at the
        assignment when they differ (the tables hold values in their units), and stored as recorded when they do not;
        every other attribute, and the bounds before the first ``learn()``, as ``object.__setattr__`` does.
        """
        if name in _RECORDED_BOUNDS and self.__dict__.get("schedule_fixed"):
            fixed = (self.__dict__.get("_fixed_schedule") or {}).get(name)
            if fixed is not None:
                recorded = np.asarray(fixed, dtype=np.float64)
                try:
                    now = check_bounds(value, len(recorded) if name == "cost_bounds" else 1, name)
                except (TypeError, ValueError) as error:
                    what = str(error) if name in str(error) else f"{name} {value!r}: {error}"
                    raise type(error)(f"{what}; the model keeps {name} {recorded.tolist()}") from None
                if name == "reward_bounds":
                    now = now[0]
                if not np.array_equal(now, recorded):
                    raise ValueError(
                        f"{name} (fixed at {recorded.tolist()}) cannot change after the first learn() (the tables hold "
                        f"values in its units): the model keeps {recorded.tolist()}; start a new model for other bounds"
                    )
                value = recorded
        super().__setattr__(name, value)

    def _check_settings(self) -> None:
        """
        Check every setting and give it its canonical type: the constructor's arguments, and the attributes of a
        loaded model. Each error names the parameter and its valid range; nothing is changed by a failed check.

        :raises ValueError: for a value outside its range (NaN and inf included)
        :raises TypeError: for a value of the wrong type
        """
        if self.cost_limit is None:
            self.cost_limit = self._env_cost_limit()
        entries = np.atleast_1d(np.asarray(self.cost_limit, dtype=object)).ravel()
        if any(isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Real) for v in entries):
            raise TypeError(f"cost_limit must be a float or a sequence of floats, got {self.cost_limit!r}")
        limits = np.atleast_1d(np.asarray(self.cost_limit, dtype=np.float64))
        if limits.ndim != 1 or not np.all(np.isfinite(limits)):
            raise ValueError(f"cost_limit must be a finite float or a sequence of them, got {self.cost_limit!r}")
        policy = self.__dict__.get("policy")
        if policy is not None and len(limits) != policy.n_constraints:
            raise ValueError(
                f"cost_limit {self.cost_limit!r} has {len(limits)} entries, but the model's tables have "
                f"{policy.n_constraints} constraint(s): give one limit per constraint (or start a new model)"
            )
        reward_bounds = check_bounds(self.reward_bounds, 1, "reward_bounds")[0]
        cost_bounds = check_bounds(self.cost_bounds, len(limits), "cost_bounds")
        team = self.team_size
        if np.any(limits < team * cost_bounds[:, 0]) or np.any(limits > team * cost_bounds[:, 1]):
            what = "cost_bounds" if team == 1 else f"{team} × cost_bounds (a team limit is a sum over agents)"
            raise ValueError(f"cost_limit {self.cost_limit!r} is outside {what} {(team * cost_bounds).tolist()}.")
        if not isinstance(self.schedule_fixed, bool):
            raise ValueError(f"schedule_fixed must be True or False, got {self.schedule_fixed!r}")
        checked = [d for d in self._settings if d.check is not None]
        values = {d.name: d.checked(getattr(self, d.name)) for d in checked}
        values.update(self._check_own_settings(values))
        margin = values.get("safety_margin", self.safety_margin)
        if np.any(limits - margin < team * cost_bounds[:, 0]):
            raise ValueError(
                f"safety_margin {margin:g} puts the aim below the least cost {(team * cost_bounds[:, 0]).tolist()}: "
                f"cost_limit - safety_margin must be at least that (cost_limit {limits.tolist()})"
            )
        credit = values.get("credit", getattr(self, "credit", "local"))
        agent_limits = self._checked_agent_cost_limit(len(limits), cost_bounds, credit)
        seed = check_seed(self.seed)
        self.cost_limit = limits
        if agent_limits is not None or "agent_cost_limit" in self.__dict__:
            self.agent_cost_limit = agent_limits
        self.n_constraints = len(limits)
        self.seed = seed
        self.reward_bounds = reward_bounds
        self.cost_bounds = cost_bounds
        for name, value in values.items():
            setattr(self, name, value)

    def _checked_agent_cost_limit(self, m: int, cost_bounds: np.ndarray, credit: str) -> np.ndarray | None:
        """
        ``agent_cost_limit`` checked and as an (N, m) float64 array (``None`` stays ``None``): a float, one entry per
        constraint or an (N, m) array, each within one agent's ``cost_bounds``, on a per-agent policy with
        ``credit="local"``. Before the model has its spaces (no env yet) the shape is checked later.

        :param m: the number of constraints
        :param cost_bounds: one agent's cost bounds, (m, 2)
        :param credit: the credit setting
        :raises TypeError: for entries that are not real numbers
        :raises ValueError: for a wrong shape, a NaN or infinite entry, an entry outside ``cost_bounds``, one agent, team
            credit, or a policy built without per-agent queues
        """
        value = getattr(self, "agent_cost_limit", None)
        if value is None:
            return None
        entries = np.atleast_1d(np.asarray(value, dtype=object)).ravel()
        if any(isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Real) for v in entries):
            raise TypeError(f"agent_cost_limit must be a float, a sequence or an (N, m) array of floats, got {value!r}")
        limits = np.asarray(value, dtype=np.float64)
        if limits.size == 0 or not np.all(np.isfinite(limits)):
            raise ValueError(f"agent_cost_limit must hold finite floats, got {value!r}")
        if getattr(self, "action_space", None) is None:  # no env yet: the shape is checked once it is there
            return limits
        n = self.team_size
        if n < 2:
            raise ValueError(
                "agent_cost_limit is a limit per agent, but the environment has a single agent: give cost_limit alone "
                "(several agents: sb3_tripleqa.wrappers.PerAgentWrapper with 'MultiAgentTabularPolicy')"
            )
        if limits.ndim == 0 or limits.shape == (m,):
            limits = np.broadcast_to(limits, (n, m)).copy()
        elif limits.shape != (n, m):
            raise ValueError(
                f"agent_cost_limit has shape {list(limits.shape)}; give a float, {m} value(s) (one per constraint) or an "
                f"({n}, {m}) array (one row per agent), for {n} agents and {m} constraint(s)"
            )
        low, high = cost_bounds[:, 0], cost_bounds[:, 1]
        if np.any(limits < low) or np.any(limits > high):
            raise ValueError(
                f"agent_cost_limit {np.asarray(value).tolist()!r} is outside one agent's cost_bounds "
                f"{cost_bounds.tolist()} (an agent's limit is in one agent's units)"
            )
        if credit != "local":
            raise ValueError(
                f'agent_cost_limit needs credit="local" (got {credit!r}): an agent\'s own queue prices its utility '
                "table, which must estimate its own cost, not the team's"
            )
        policy = self.__dict__.get("policy")
        if policy is not None and not getattr(policy, "agent_queues", False):
            raise ValueError(
                "agent_cost_limit needs a virtual queue per agent, and this model's policy was built without them "
                "(agent_cost_limit was None): start a new model with agent_cost_limit"
            )
        return limits

    def _check_own_settings(self, values: dict[str, Any]) -> dict[str, Any]:
        """
        The checks of the algorithm's settings that depend on one another or on the state of the model (after each
        declared setting passed its own check).

        :param values: the checked values of the declared settings, by name
        :return: further checked values to set, by name
        """
        return {}

    def _env_cost_limit(self) -> Any:
        """
        The ``cost_limit`` the environment states (an attribute of the env or of a wrapper around it).

        :raises ValueError: when there is no environment, or it states no limit
        """
        env = getattr(self, "env", None)
        limits = []
        if env is not None:
            try:
                limits = env.get_attr("cost_limit")
            except AttributeError:
                limits = []
        stated = [limit for limit in limits if limit is not None]
        if (not stated or len(stated) != len(limits)) and self.__dict__.pop("_file_gives_cost_limit", False):
            return self.team_size * np.asarray(self.cost_bounds, dtype=np.float64).reshape(-1, 2)[:, 0]
        if not stated or len(stated) != len(limits):
            where = "no environment was given" if env is None else "the environment states none (no cost_limit)"
            name = type(self).__name__
            raise ValueError(f"{name} needs a cost limit, and {where}: pass {name}(..., cost_limit=limit).")
        first = np.asarray(stated[0], dtype=object)
        if any(not np.array_equal(np.asarray(limit, dtype=object), first) for limit in stated[1:]):
            raise ValueError(f"the environments of the VecEnv state different cost limits {stated}: pass cost_limit=.")
        return stated[0]

    # ------------------------------------------------------------------ setup
    @staticmethod
    def _wrap_env(env: GymEnv, verbose: int = 0, monitor_wrapper: bool = True) -> VecEnv:
        """SB3's wrapping, with a :class:`TabularVecEnv` for a gymnasium environment (SB3: a ``DummyVecEnv``)."""
        if not isinstance(env, VecEnv):
            gym_env = _patch_env(env)
            if monitor_wrapper and not is_wrapped(gym_env, Monitor):
                gym_env = Monitor(gym_env)
            env = TabularVecEnv([lambda: gym_env])
        return BaseAlgorithm._wrap_env(env, verbose, monitor_wrapper)

    def _setup_model(self) -> None:
        source = self.__dict__.pop("_loading_from", None)
        if source is not None:  # in load(): the settings come from the file
            try:
                self._check_settings()
            except (TypeError, ValueError) as error:
                raise impossible_file(source, str(error)) from None
        self._check_margin_reachable()
        # Seeds the global generators, the action space and the env; the learner's own generator is left
        # alone, so that a loaded model continues its stream.
        BaseAlgorithm.set_random_seed(self, self.seed)
        self.policy_kwargs = dict(self.policy_kwargs)  # a copy: the caller's dict may serve another model
        self.policy_kwargs.setdefault("n_constraints", self.n_constraints)
        if getattr(self, "agent_cost_limit", None) is not None:  # a virtual queue per agent besides the team's
            self.policy_kwargs.setdefault("agent_queues", True)
        budget = self.__dict__.pop("_loading_budget", None)
        if budget is not None:  # load(memory_budget=...), or the safe load: the caller's bound, never the file's
            self.policy_kwargs["memory_budget"] = budget
        kwargs = dict(self.policy_kwargs)
        if "memory_budget" not in kwargs:  # saved with the tables, so that a load applies the same bound
            declared = None if self.env is None else _declared_memory_budget(self.env)  # a wrapper's covers its tables
            if declared is not None or source is None:
                kwargs["memory_budget"] = self.policy_kwargs["memory_budget"] = declared or DEFAULT_MEMORY_BUDGET
            else:  # a file saved before the bound existed: its tables were allocated once already
                kwargs["memory_budget"] = None
        if "table" not in kwargs and "table_rows" not in kwargs and self.env is not None:
            declared_rows = _declared_table_rows(self.env)  # a wrapper's hashed tables (what its budget counted)
            if declared_rows is not None:
                kwargs.update(table="hashed", table_rows=declared_rows)
                self.policy_kwargs.update(table="hashed", table_rows=declared_rows)
        self.policy = cast(TabularPolicy, self.policy_class(self.observation_space, self.action_space, **kwargs))
        if self.verbose >= 1:  # the bytes were computed, and checked against the budget, before the allocation
            kind = "dense" if self.policy.table_rows is None else f"hashed, {self.policy.table_rows:,} rows"
            print(
                f"{type(self).__name__}: {kind} tables of {self.policy.table_bytes:,} bytes "
                f"({_format_bytes(self.policy.table_bytes)})"
            )
        self.policy = self.policy.to(self.device)
        if self.policy.n_constraints != self.n_constraints:
            raise ValueError(
                f"policy_kwargs n_constraints={self.policy.n_constraints} does not match cost_limit ({self.n_constraints})"
            )
        if getattr(self, "agent_cost_limit", None) is not None and not self.policy.agent_queues:
            raise ValueError("agent_cost_limit needs policy_kwargs agent_queues=True (a virtual queue per agent)")
        self.policy.rng = self._predict_rng  # saved with the model, so a loaded model continues its stream
        if self.schedule_fixed and self.eta is not None:
            self.policy.eta.fill_(self.eta)

    def _env_model(self) -> Any:
        """The environment's exact model (a :class:`~sb3_tripleqa.cmdp.TabularCMDP` from the first env's
        ``transition_model()``), or ``None`` without an environment or one without a model."""
        from sb3_tripleqa.cmdp import TabularCMDP

        env = getattr(self, "env", None)
        if env is None:
            return None
        try:
            model = env.env_method("transition_model", indices=0)[0]
        except AttributeError:
            return None
        return model if isinstance(model, TabularCMDP) else None

    def _check_margin_reachable(self) -> None:
        """
        A ``safety_margin`` that aims a single agent's cost below the least its environment's exact model achieves is
        refused (the queue would price the cost for ever, at the reward's expense, with no warning as the cost ends
        under the limit). Checked where the environment has a ``transition_model()``; the cost bounds' check covers
        the rest.
        """
        margin = float(self.safety_margin)
        if margin <= 0 or self.team_size != 1:
            return
        model = self._env_model()
        if model is None or model.n_constraints != self.n_constraints:
            return
        from sb3_tripleqa.cmdp import TabularCMDP
        from sb3_tripleqa.oracle import solve_cmdp

        least = np.array(
            [
                -solve_cmdp(TabularCMDP(model.P, -model.C[k], model.C, model.initial_distribution), None).reward
                for k in range(model.n_constraints)
            ]
        )
        room = np.asarray(self.cost_limit, dtype=np.float64) - least
        if np.any(margin > room + 1e-12):
            k = int(np.argmin(room))
            raise ValueError(
                f"safety_margin {margin:g} aims the cost{'' if self.n_constraints == 1 else f' {k}'} at "
                f"{float(self.cost_limit[k]) - margin:.6g}, below the least achievable cost {least[k]:.6g} of the "
                f"environment's transition_model(): give a safety_margin of at most {max(float(room[k]), 0.0):.6g}"
            )

    def set_random_seed(self, seed: int | None = None) -> None:
        """
        Seed python, numpy, torch, the action space, the env and the learner's own generator.

        :param seed: ``None`` (leave every generator as it is) or an integer in [0, 2**32)
        """
        seed = check_seed(seed)
        super().set_random_seed(seed)
        if seed is not None:
            self._rng = np.random.default_rng([seed, LEARNER_STREAM])
            self._predict_rng = np.random.default_rng([seed, PREDICT_STREAM])
            if hasattr(self, "policy"):
                self.policy.rng = self._predict_rng

    @property
    def n_agents(self) -> int:
        """Number of agents (tables) of the policy."""
        return self.policy.n_agents

    @property
    def team_size(self) -> int:
        """Number of agents the action space describes (``MultiDiscrete``: one entry per agent)."""
        space = getattr(self, "action_space", None)
        return int(np.asarray(space.nvec).size) if isinstance(space, spaces.MultiDiscrete) else 1

    @property
    def rho(self) -> np.ndarray:
        """
        ρ, the utility threshold of each constraint: ``1 - normalized (cost_limit - safety_margin)``. For several
        agents ``cost_limit`` is the team's (a sum over agents) and ρ that of the team mean per agent.
        """
        low, high = self.cost_bounds[:, 0], self.cost_bounds[:, 1]
        return 1.0 - ((self.cost_limit - self.safety_margin) / self.team_size - low) / (high - low)

    @property
    def agent_rho(self) -> np.ndarray | None:
        """
        ρ_i, each agent's own utility threshold per constraint, (N, m): ``1 - normalized agent_cost_limit``
        (``None`` without per-agent limits).
        """
        limits = getattr(self, "agent_cost_limit", None)
        if limits is None:
            return None
        low, high = self.cost_bounds[:, 0], self.cost_bounds[:, 1]
        return 1.0 - (np.asarray(limits, dtype=np.float64) - low) / (high - low)

    # ------------------------------------------------------------------ the schedule and the rule
    def _fix_schedule(self, total_steps: int) -> None:
        """
        What the first ``learn()`` derives from its steps (the schedule), then :meth:`_first_learn_record`,
        ``schedule_fixed`` and the rule.

        :param total_steps: the steps of the first ``learn()``
        """
        raise NotImplementedError

    def rule(self) -> core.Rule:
        """
        The rule the next ``learn()`` runs, typed (:class:`sb3_tripleqa.common.core.Rule`). Only once the first
        ``learn()`` has fixed the schedule.

        :raises RuntimeError: before the first ``learn()``
        """
        raise NotImplementedError

    def _first_learn_record(self, rule: core.Rule) -> dict[str, Any]:
        """
        What the first ``learn()`` fixed for good: for each declaration with a ``record`` key, the rule's field of that
        name, or the setting's value when the rule has no such field.

        :param rule: the rule of the first ``learn()``
        :return: the values by record key
        """
        fields = rule._fields
        record = {
            d.record: getattr(rule, d.record) if d.record in fields else getattr(self, d.name)
            for d in self.hyperparameters
            if d.record is not None
        }
        # Arrays (the bounds) as nested lists: the record compares with ``==`` and is saved with the model.
        return {key: value.tolist() if isinstance(value, np.ndarray) else value for key, value in record.items()}

    def _shown_record(self, key: str, value: Any) -> str:
        """A recorded value as the refusal of its change shows it (in its setting's units)."""
        return f"{value:g}" if isinstance(value, (int, float)) else repr(value)

    def _record_allows(self, key: str, fixed: Any, now: Any) -> bool:
        """Whether the value ``now`` of a recorded quantity keeps the value ``fixed`` by the first ``learn()``."""
        return now == fixed

    def _apply_settings(self) -> None:
        """
        Check the settings again and let the rule read them: a setting changed on the model (``model.exploration =
        0.05``, ``model.cost_limit = 0.1``, ``load(path, tightness=0.02)``) takes effect at the next ``learn()``
        and is what ``save`` writes. The quantities the first ``learn()`` fixed (the declarations with a
        ``record``), on which the counters and the tables depend, cannot change.

        :raises ValueError: for a setting out of its range, or one of those fixed quantities changed
        """
        self._check_settings()
        if not self.schedule_fixed:
            self._rule = None
            return
        rule = self.rule()
        if self._fixed_schedule is None:  # a file saved before the record existed
            self._fixed_schedule = self._legacy_fixed_schedule(rule)
        fixed, now = self._fixed_schedule, self._first_learn_record(rule)
        changed = []
        for d in self.hyperparameters:
            key = d.record
            if key is not None and key in fixed and not self._record_allows(key, fixed[key], now[key]):
                changed.append(f"{d.name} (fixed at {self._shown_record(key, fixed[key])})")
        if changed:
            raise ValueError(
                f"{', '.join(changed)} cannot change after the first learn() fixed the schedule (the counters and "
                "the tables depend on it); start a new model instead"
            )
        self._rule = rule
        self.policy.eta.fill_(rule.eta)

    def _legacy_fixed_schedule(self, rule: core.Rule) -> dict[str, Any]:
        """What the first ``learn()`` of a file of 0.1 or of 0.2.0.dev0 before the records fixed (its vector says it)."""
        legacy = self.policy.legacy_hyperparameters or {}
        fixed = self._first_learn_record(rule)
        for key, value in fixed.items():
            if key in rule._fields:
                fixed[key] = type(value)(legacy.get(key, value))
        if "schedule" in fixed:
            fixed["schedule"] = self.__dict__.pop("_schedule_used", None) or self.schedule
        return fixed

    # ------------------------------------------------------------------ learning
    def learn(
        self: SelfTabularAlgorithm,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 10_000,
        tb_log_name: str | None = None,
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfTabularAlgorithm:
        """
        Learn for ``total_timesteps`` environment steps (summed over the environments of the VecEnv).

        :param total_timesteps: The number of environment steps to train for: a positive integer (an integral
            float such as ``1e6`` is taken as the integer) below 2**53
        :param callback: callback(s) called at every step with state of the algorithm
        :param log_interval: dump the logs every ``log_interval`` steps (and at the end); a
            continuing task has no episodes to count
        :param tb_log_name: the name of the run for TensorBoard logging (``None``: the class's name)
        :param reset_num_timesteps: whether or not to reset the current timestep number (in logging).
            The tables, the virtual queue and the schedule are kept either way.
        :param progress_bar: Display a progress bar using tqdm and rich.
        :return: the trained model
        """
        total_timesteps = check_integer(total_timesteps, "total_timesteps")
        log_interval = check_integer(log_interval, "log_interval")
        if not reset_num_timesteps and self.num_timesteps + total_timesteps >= MAX_STEPS:
            raise ValueError(
                f"total_timesteps {total_timesteps} after {self.num_timesteps} steps would reach "
                f"{self.num_timesteps + total_timesteps}: a run counts at most 2**53 - 1 steps."
            )
        self._apply_settings()  # a setting changed on the model is checked before anything runs
        if not self.schedule_fixed:
            self._fix_schedule(total_timesteps)
        total_timesteps, callback = self._setup_learn(
            total_timesteps, callback, reset_num_timesteps, tb_log_name or type(self).__name__, progress_bar
        )
        callback.on_training_start(locals(), globals())
        assert self.env is not None
        world, reason = self._choose_loop(callback)
        if world is not None:
            self._run_compiled(world, total_timesteps, callback, log_interval)
        else:
            self._run_per_step(total_timesteps, callback, log_interval)
        callback.on_training_end()
        times = self.constraint_history.get("timesteps")
        if not times or times[-1] != int(self.policy.counters[core.CNT_STEPS]):
            self.dump_logs()  # the figures at the end
        self._warn_if_over_limit()
        self._after_learn()
        return self

    def _after_learn(self) -> None:
        """What a learner checks at the end of each ``learn()``, after the limit's warning (nothing here)."""

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, BaseCallback]:
        """SB3's ``_setup_learn``; an environment whose ``reset`` is not gymnasium's gets an error that says why."""
        with EXPLAIN_ENV_API_ERRORS:
            return super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)

    def _choose_loop(self, callback: BaseCallback) -> tuple[CompiledWorld | None, str]:
        if self.loop == "per-step":
            world, reason = None, "loop='per-step'"
        else:
            world, reason = find_compiled_world(self.env)
            if world is not None and world.n_costs != self.n_constraints:
                raise ValueError(
                    f"The environment has {world.n_costs} cost signal(s), but {type(self).__name__} has "
                    f"{self.n_constraints} "
                    f"cost limit(s) {self.cost_limit.tolist()}: give one limit per cost."
                )
            if world is not None:
                reason = compiled_callback_reason(callback)
                if reason:
                    world = None
                    if self.loop == "auto" and reason != self.last_loop_reason:
                        warnings.warn(
                            f"{type(self).__name__}.learn() uses the per-step loop: {reason}. The compiled loop calls "
                            "callbacks only at their period; give the callback a `compiled_period` "
                            "attribute, or pass loop='per-step' to silence this.",
                            stacklevel=3,
                        )
            if world is None and self.loop == "compiled":
                raise ValueError(f"loop='compiled' is not possible: {reason}.")
        if world is None and self.verbose >= 1 and reason != self.last_loop_reason:
            print(f"{type(self).__name__}: per-step loop ({reason})")
        self.last_loop = "per-step" if world is None else "compiled"
        self.last_loop_reason = reason
        return world, reason

    def _run_compiled(
        self, world: CompiledWorld, total_timesteps: int, callback: BaseCallback, log_interval: int
    ) -> None:
        assert self._rule is not None and self.action_space.shape is not None  # learn() fixed the rule
        run = WorldRunner(self.policy.tables(), self._rule, world, self.action_space.shape, self.policy.row_map())
        progress = run.progress
        next_log = (self.num_timesteps // log_interval + 1) * log_interval
        base = self.num_timesteps

        def account() -> None:  # the steps that were learned (idempotent)
            self.num_timesteps = base + int(progress[0])
            self._last_obs = world.observe()

        callback.on_rollout_start()
        try:
            while self.num_timesteps < total_timesteps:
                target = min(total_timesteps, next_log, self.num_timesteps + steps_to_next_call(callback))
                base = self.num_timesteps
                progress[:] = 0
                go_on = True
                try:
                    run(self._rng, target - base)
                finally:
                    # also after an interrupt, and to its end if an interrupt lands in it
                    try:
                        account()
                    except BaseException:
                        account()
                        raise
                    if int(progress[0]) > 0:
                        go_on = advance_callbacks(callback, int(progress[0]), self.num_timesteps, run.step_locals)
                if progress[2] < 0:
                    raise self._signal_error(int(progress[2]), run.step.rewards, run.step.costs, self._last_obs)
                if not go_on:
                    break
                self._update_current_progress_remaining(self.num_timesteps, total_timesteps)
                if self.num_timesteps >= next_log:
                    self.dump_logs()
                    next_log = (self.num_timesteps // log_interval + 1) * log_interval
        finally:
            callback.on_rollout_end()

    def _run_per_step(self, total_timesteps: int, callback: BaseCallback, log_interval: int) -> None:
        env: VecEnv = self.env  # type: ignore[assignment]
        n_envs, n_agents, m = env.num_envs, self.n_agents, self.n_constraints
        tables, rule, step = self.policy.tables(), self._rule, core.make_step(n_envs, n_agents, m)
        assert rule is not None  # learn() fixed the rule
        counters = tables.counters
        row_map = self.policy.row_map()
        hashed = self.policy.table_rows is not None
        # the compiled entries for these records: a call skips numba's type dispatch (7 µs for records, 0.6 µs)
        select = core.entry_point(core.select_actions, tables, rule, step, -1, -1, -1)
        learn = core.entry_point(core.process_transitions, tables, rule, step, True, -1, -1, -1)
        single = n_agents == 1 and isinstance(self.action_space, spaces.Discrete)
        next_log = (self.num_timesteps // log_interval + 1) * log_interval
        callback.on_rollout_start()
        pending: tuple[Any, np.ndarray, np.ndarray, list[dict[str, Any]]] | None = None
        steps_before = timesteps_before = 0
        try:
            while self.num_timesteps < total_timesteps:
                # (the observation, not the last next_states: a time limit's reset is the next start; a hashed table
                # looks it up here, once per step as the compiled loop does, so both count the same look-ups)
                step.states[:] = self._states(self._last_obs)
                if hashed:
                    self._rows(row_map, step.states)
                self._rng.random(out=step.uniforms)
                if select(tables, rule, step, -1, -1, -1) < 0:
                    raise self._signal_error(core.ERR_STATE, step.rewards, step.costs, step.states)
                env_actions = step.actions[:, 0] if single else step.actions
                steps_before, timesteps_before = int(counters[core.CNT_STEPS]), self.num_timesteps
                with EXPLAIN_ENV_API_ERRORS:
                    pending = env.step(env_actions)
                new_obs, rewards, dones, infos = pending
                self.num_timesteps = timesteps_before + n_envs
                self._learn_step(learn, tables, rule, step, *pending)
                self._last_obs = cast(np.ndarray, new_obs)
                pending = None
                self._episode_num += int(dones.sum())
                actions = env_actions  # noqa: F841  (the callback local, shaped as SB3's)
                callback.update_locals(locals())
                if not callback.on_step():
                    break
                self._update_info_buffer(infos, dones)
                self._update_current_progress_remaining(self.num_timesteps, total_timesteps)
                if self.num_timesteps >= next_log:
                    self.dump_logs()
                    next_log = (self.num_timesteps // log_interval + 1) * log_interval
        except BaseException as error:
            if pending is not None:  # the env moved: keep its position, and count what was learned of the step
                self._last_obs = cast(np.ndarray, pending[0])
                try:
                    # An interrupt can land after process_transitions learned the step (the counters moved) or
                    # before: learn it then, once, so that the model stays where the env is.
                    if isinstance(error, KeyboardInterrupt) and int(counters[core.CNT_STEPS]) == steps_before:
                        self._learn_step(learn, tables, rule, step, *pending)
                finally:
                    self.num_timesteps = timesteps_before + int(counters[core.CNT_STEPS]) - steps_before
            raise
        finally:
            callback.on_rollout_end()

    def _learn_step(
        self,
        learn: Callable[..., int],
        tables: core.Tables,
        rule: core.Rule,
        step: core.Step,
        new_obs: Any,
        rewards: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        """
        Learn from one step of the VecEnv: its signals and next states into ``step``, then the rule (``learn``: the
        compiled entry of :func:`core.process_transitions`).
        """
        self._read_signals(rewards, infos, step.rewards, step.costs)
        next_states = step.next_states
        next_states[:] = self._states(new_obs)
        if dones.any():
            for e in np.flatnonzero(dones):
                # A time limit cuts a continuing task: learn from the true next state. A real termination
                # continues from the reset state (the usual reduction of an episodic task to a continuing one).
                if infos[e].get("TimeLimit.truncated", False) and "terminal_observation" in infos[e]:
                    next_states[e] = self._states(infos[e]["terminal_observation"])[0]
        if self.policy.table_rows is not None:
            self._rows(self.policy.row_map(), next_states)
        frames = learn(tables, rule, step, True, -1, -1, -1)
        if frames < 0:
            raise self._signal_error(frames, step.rewards, step.costs, next_states)

    def _states(self, obs: Any) -> np.ndarray:
        """VecEnv observations as an (E, N) int64 array of table indices (non-integral ones refused)."""
        return observation_states(obs, self.n_agents, self.observation_space)

    def _rows(self, row_map: core.RowMap, states: np.ndarray) -> None:
        """
        A hashed table's rows of the observations ``states`` (E, N), in place (:func:`core.lookup_rows`, as the
        compiled loop looks them up).

        :raises ValueError: for an observation outside the observation space (then nothing is changed)
        """
        if core.lookup_rows(row_map, states, -1, -1) < 0:
            raise self._signal_error(core.ERR_STATE, np.zeros(0), np.zeros(0), states)

    # ------------------------------------------------------------------ figures and logging
    def constraint_figures(self) -> dict[str, Any]:
        """
        The learner's current figures, in the user's units (team sums for several agents).

        :return: a dict with ``timesteps`` (transitions learned), ``frame``, ``avg_reward`` and
            ``avg_cost`` (since the first ``learn()``), ``frame_avg_reward`` and ``frame_avg_cost`` (the
            last complete frame), ``constraint_violation`` (``max(0, avg_cost − cost_limit)``), ``virtual_queue`` (Z),
            ``lagrange_multiplier`` (Z/η in reward per unit of cost: the estimate of λ*), and per-agent
            ``agent_avg_reward`` / ``agent_avg_cost``; with per-agent limits (``agent_cost_limit``) also, each
            (N, m), ``agent_cost_limit``, ``agent_constraint_violation`` (``max(0, agent_avg_cost −
            agent_cost_limit)``), ``agent_virtual_queue`` (Z_i) and ``agent_lagrange_multiplier`` (Z_i/η; agent i's
            cost is priced at the sum of the team's and its own); with a hashed table (``policy_kwargs={"table":
            "hashed", "table_rows": R}``) also ``table_rows`` (R) and, one entry per table, ``table_rows_used``,
            ``table_shared_observations`` (observations that share a row: collisions) and ``table_shared_lookups``
            (:meth:`~sb3_tripleqa.common.policies.TabularPolicy.row_figures`)
        """
        counters = self.policy.counters.numpy()
        stats = self.policy.stats.numpy()
        steps = max(int(counters[core.CNT_STEPS]), 1)
        z = self.policy.virtual_queue.numpy().copy()
        eta = float(self.eta) if self.eta else 1.0
        scale = (self.reward_bounds[1] - self.reward_bounds[0]) / (self.cost_bounds[:, 1] - self.cost_bounds[:, 0])
        avg_cost = stats[core.STATS_TOTAL, 1:] / steps
        return {
            "timesteps": int(counters[core.CNT_STEPS]),
            "frame": int(counters[core.CNT_FRAME_INDEX]),
            "avg_reward": float(stats[core.STATS_TOTAL, 0] / steps),
            "avg_cost": avg_cost,
            "frame_avg_reward": float(stats[core.STATS_LAST_FRAME, 0]),
            "frame_avg_cost": stats[core.STATS_LAST_FRAME, 1:].copy(),
            "constraint_violation": np.maximum(avg_cost - self.cost_limit, 0.0),
            "virtual_queue": z,
            "lagrange_multiplier": z / eta * scale,
            "agent_avg_reward": stats[core.STATS_AGENT0 :, 0] / steps,
            "agent_avg_cost": stats[core.STATS_AGENT0 :, 1:] / steps,
            **self._agent_limit_figures(stats[core.STATS_AGENT0 :, 1:] / steps, eta, scale),
            **{name if name == "table_rows" else f"table_{name}": v for name, v in self.policy.row_figures().items()},
        }

    def _agent_limit_figures(self, agent_avg_cost: np.ndarray, eta: float, scale: np.ndarray) -> dict[str, Any]:
        """The per-agent limits' figures of :meth:`constraint_figures` (none without ``agent_cost_limit``)."""
        limits = getattr(self, "agent_cost_limit", None)
        if limits is None or not getattr(self.policy, "agent_queues", False):
            return {}
        z = self.policy.agent_virtual_queue.numpy().copy()
        limits = np.asarray(limits, dtype=np.float64)
        return {
            "agent_cost_limit": limits.copy(),
            "agent_constraint_violation": np.maximum(agent_avg_cost - limits, 0.0),
            "agent_virtual_queue": z,
            "agent_lagrange_multiplier": z / eta * scale,
        }

    def _recent_cost(
        self, steps: int, avg_cost: np.ndarray, fraction: float = 0.1, key: str = "avg_cost"
    ) -> np.ndarray:
        """The average cost (``key`` of the history) since the first log point of the last ``fraction`` of the steps."""
        times = self.constraint_history.get("timesteps", [])
        past = self.constraint_history.get(key, [])
        start = (1.0 - fraction) * steps
        index = next((i for i, t in enumerate(times) if t >= start), None)
        if index is None or times[index] >= steps or len(past) != len(times):
            return avg_cost.copy()
        t0 = times[index]
        return (avg_cost * steps - np.asarray(past[index]) * t0) / (steps - t0)

    def limit_tolerances(self) -> np.ndarray:
        """
        How far each running average cost may exceed its limit before :meth:`limit_breaches` counts it:
        :data:`LIMIT_TOLERANCE` in the cost's units (that share of a limit above 1), but at most
        :data:`LIMIT_RELATIVE_TOLERANCE` of the limit's distance from the (team's) lower cost bound.

        :return: one tolerance per constraint, in the cost's units
        """
        return _limit_tolerances(self.cost_limit, self.team_size * np.asarray(self.cost_bounds, dtype=np.float64))

    def limit_breaches(self) -> list[str]:
        """
        Whether the run so far keeps its limits: a sentence per limit broken, empty when every one is kept.

        A limit is broken when the running average cost, or the average over the last tenth of the steps
        (from the log points), is above it by more than :meth:`limit_tolerances` (0.005 in the cost's units, that
        share of a limit above 1, and at most 5% of the limit's distance from the cost's lower bound). ``learn()`` warns with these sentences
        (:class:`ConstraintViolationWarning`), ``sb3-tripleqa train --strict`` exits with status 1.

        :return: the sentences, e.g. ``"the running average cost 0.1720 is above its limit 0.15"``
        """
        figures = self.constraint_figures()
        if figures["timesteps"] == 0:
            return []
        recent = self._recent_cost(figures["timesteps"], figures["avg_cost"])
        tolerance = self.limit_tolerances()
        breaches = []
        for k in range(self.n_constraints):
            which = "" if self.n_constraints == 1 else f" of constraint {k}"
            for what, cost in (("running average", figures["avg_cost"]), ("last tenth's average", recent)):
                if cost[k] > self.cost_limit[k] + tolerance[k]:
                    breaches.append(f"the {what} cost{which} {cost[k]:.4f} is above its limit {self.cost_limit[k]:.4g}")
        if "agent_cost_limit" in figures:
            limits, costs = figures["agent_cost_limit"], figures["agent_avg_cost"]
            recent_agents = self._recent_cost(figures["timesteps"], costs, key="agent_avg_cost")
            for i in range(len(limits)):
                agent_tolerance = _limit_tolerances(limits[i], self.cost_bounds)
                for k in range(self.n_constraints):
                    which = "" if self.n_constraints == 1 else f" of constraint {k}"
                    for what, cost in (("running average", costs[i]), ("last tenth's average", recent_agents[i])):
                        if cost[k] > limits[i, k] + agent_tolerance[k]:
                            breaches.append(
                                f"agent {i}'s {what} cost{which} {cost[k]:.4f} is above its limit {limits[i, k]:.4g}"
                            )
        return breaches

    def _warn_if_over_limit(self) -> None:
        breaches = self.limit_breaches()
        if breaches:  # two lines of about 120 characters; the rest in limit_breaches() and the warning's doc
            which = f"all {len(breaches)} breaches" if len(breaches) > 1 else "the breach"
            warnings.warn(
                f"{type(self).__name__} ended over its limit after {self.constraint_figures()['timesteps']:,} steps: {breaches[0]}\n"
                f"{which} in model.limit_breaches(); is the limit feasible (solve_cmdp)? more in the warning's doc",
                ConstraintViolationWarning,
                stacklevel=3,
            )

    def _record_figures(self) -> dict[str, Any]:
        figures = self.constraint_figures()
        history = self.constraint_history
        for key in (
            "timesteps",
            "frame",
            "avg_reward",
            "avg_cost",
            "frame_avg_reward",
            "frame_avg_cost",
            "virtual_queue",
        ):
            value = figures[key]
            history.setdefault(key, []).append(value.tolist() if isinstance(value, np.ndarray) else value)
        if "agent_cost_limit" in figures:  # with per-agent limits (their last tenth's average reads it)
            for key in ("agent_avg_cost", "agent_virtual_queue"):
                history.setdefault(key, []).append(figures[key].tolist())
        return figures

    def dump_logs(self) -> None:
        """Write the constraint figures and the time figures to the logger and dump them."""
        figures = self._record_figures()
        m = self.n_constraints

        def suffix(k: int) -> str:
            return "" if m == 1 else f"_{k}"

        self.logger.record("rollout/avg_reward", figures["avg_reward"])
        self.logger.record("rollout/frame_avg_reward", figures["frame_avg_reward"])
        for k in range(m):
            self.logger.record(f"rollout/avg_cost{suffix(k)}", float(figures["avg_cost"][k]))
            self.logger.record(f"rollout/frame_avg_cost{suffix(k)}", float(figures["frame_avg_cost"][k]))
            self.logger.record(f"rollout/cost_limit{suffix(k)}", float(self.cost_limit[k]))
            self.logger.record(f"rollout/constraint_violation{suffix(k)}", float(figures["constraint_violation"][k]))
            self.logger.record(f"train/virtual_queue{suffix(k)}", float(figures["virtual_queue"][k]))
            self.logger.record(f"train/lagrange_multiplier{suffix(k)}", float(figures["lagrange_multiplier"][k]))
        if self.n_agents > 1:
            for i in range(self.n_agents):
                self.logger.record(f"agents/avg_reward_{i}", float(figures["agent_avg_reward"][i]))
                for k in range(m):
                    self.logger.record(f"agents/avg_cost{suffix(k)}_{i}", float(figures["agent_avg_cost"][i, k]))
                    if "agent_cost_limit" in figures:  # each agent's own limit and queue
                        for name in ("cost_limit", "constraint_violation", "virtual_queue", "lagrange_multiplier"):
                            value = float(figures[f"agent_{name}"][i, k])
                            self.logger.record(f"agents/{name}{suffix(k)}_{i}", value)
        if "table_rows" in figures:  # a hashed table: its rows used and its collisions, summed over the tables
            for name in ("rows_used", "shared_observations", "shared_lookups"):
                self.logger.record(f"train/table_{name}", int(np.sum(figures[f"table_{name}"])))
        self.logger.record("train/frame", figures["frame"])
        if self.ep_info_buffer:
            self.logger.record("rollout/ep_rew_mean", safe_mean([ep["r"] for ep in self.ep_info_buffer]))
            self.logger.record("rollout/ep_len_mean", safe_mean([ep["l"] for ep in self.ep_info_buffer]))
        time_elapsed = max((time.time_ns() - self.start_time) / 1e9, sys.float_info.epsilon)
        fps = int((self.num_timesteps - self._num_timesteps_at_start) / time_elapsed)
        self.logger.record("time/fps", fps)
        self.logger.record("time/time_elapsed", int(time_elapsed), exclude="tensorboard")
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        self.logger.dump(step=self.num_timesteps)
