"""
The compiled learning loop: the whole Triple-QA run in numba for environments whose dynamics are
compiled, calling the same update functions as the per-step ``learn()`` loop (:mod:`sb3_tripleqa.core`).

An environment takes this path when it (or a wrapper around it) offers
``tripleqa_compiled_world() -> CompiledWorld | None`` (``None``: not this time): the built-in grid worlds, their multi-agent wrappers and
:class:`sb3_tripleqa.envs.TabularCMDPEnv`. The loop steps the environment's own state arrays and draws
from the environment's own ``np_random`` generator exactly as its Python ``step()`` does, so with the
same seed both paths produce the same trajectory.

No Python object enters the compiled code: the learner's and the environment's generators (numpy's PCG64)
are passed as their states (:mod:`sb3_tripleqa._pcg64`), which are written back into the generators after
every run, also when the run ends in an error or a Ctrl-C. (numba's own support for Generator arguments
runs Python code while unboxing them, which a Ctrl-C can make it dereference NULL, and leaks a reference
at every call of code compiled without reference counting.) An environment whose ``np_random`` is another
bit generator takes the per-step loop.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from sb3_tripleqa import _pcg64, core
from sb3_tripleqa._jit import jit
from sb3_tripleqa.envs.grid_world import GridWorldEnv
from sb3_tripleqa.envs.tabular import TabularCMDPEnv, tabular_step
from sb3_tripleqa.envs.world import world_step

#: Kinds of compiled world.
WORLD_GRID = 0  # the grid world of sb3_tripleqa.envs.world, N agents
WORLD_TABULAR = 1  # a tabular CMDP given by its cumulative transition table

#: How the learner's agents see the world's agents.
VIEW_AGENTS = 0  # learner agent i is world agent i (single agent, per-agent tables)
VIEW_JOINT = 1  # one learner agent over the joint state and joint action (mixed radix, agent 0 lowest)

_EMPTY_I = np.zeros(1, dtype=np.int64)
_EMPTY_F1 = np.zeros(1, dtype=np.float64)


@dataclass
class CompiledWorld:
    """
    What the compiled loop needs of an environment.

    :param kind: ``WORLD_GRID`` or ``WORLD_TABULAR``
    :param state: int64 (N_world,), the environment's live state (positions), mutated in place
    :param rng: the environment's generator (``env.np_random``, a PCG64 generator), advanced by each run
    :param observe: returns the observation the Python env would return now (for ``_last_obs``)
    :param view: ``VIEW_AGENTS`` or ``VIEW_JOINT``
    :param n_states: states per world agent (for the joint encoding)
    :param n_actions: actions per world agent (for the joint encoding)
    :param slip_prob: and the fields below: the world's dynamics, the grid world's (``move`` ...
        ``homes``) or the tabular CMDP's (``cum_p``, ``reward``, ``cost``), as :func:`compiled_runner`'s loop
        reads them
    :param step_signals: the reward and the ``info`` that the Python env's ``step()`` returns, from the
        world's rewards and costs of a step (float64 ``(N_world,)`` and ``(max(N_world, m),)``), for the
        step locals of callbacks; default: the single-agent envs' (``{"cost": ...}``)
    """

    kind: int
    state: np.ndarray
    rng: np.random.Generator
    observe: Callable[[], Any]
    view: int = VIEW_AGENTS
    n_states: int = 1
    n_actions: int = 1
    slip_prob: float = 0.0
    goal_state: int = -1
    no_overlap: bool = False
    move: np.ndarray = field(default_factory=lambda: np.zeros((1, 1), dtype=np.int64))
    arrival_reward: np.ndarray = field(default_factory=lambda: _EMPTY_F1)
    arrival_cost: np.ndarray = field(default_factory=lambda: _EMPTY_F1)
    start_states: np.ndarray = field(default_factory=lambda: _EMPTY_I)
    homes: np.ndarray = field(default_factory=lambda: _EMPTY_I)
    cum_p: np.ndarray = field(default_factory=lambda: np.ones((1, 1, 1)))
    reward: np.ndarray = field(default_factory=lambda: np.zeros((1, 1, 1)))
    cost: np.ndarray = field(default_factory=lambda: np.zeros((1, 1, 1, 1)))
    step_signals: Callable[[np.ndarray, np.ndarray], tuple[float, dict[str, Any]]] | None = None
    #: The last step's learner signals (scratch space of :func:`world_runner`), for error messages.
    scratch_rewards: np.ndarray = field(default_factory=lambda: np.zeros(0))
    scratch_costs: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def n_costs(self) -> int:
        """Number of cost signals of the world (one for the grid world)."""
        return int(self.cost.shape[0]) if self.kind == WORLD_TABULAR else 1


#: Wrappers that change neither observations, actions, rewards nor infos' costs: the compiled loop may
#: step beneath them. (``Monitor`` only records episodes, which a continuing task does not have.)
def _pure_wrappers() -> tuple[type, ...]:
    from gymnasium.wrappers import OrderEnforcing, PassiveEnvChecker
    from stable_baselines3.common.monitor import Monitor

    return (OrderEnforcing, PassiveEnvChecker, Monitor)


def find_compiled_world(vec_env: Any) -> tuple[CompiledWorld | None, str]:
    """
    The compiled description of a VecEnv's environment, or why there is none.

    :param vec_env: the algorithm's VecEnv
    :return: ``(world, "")`` or ``(None, reason)``
    """
    from stable_baselines3.common.vec_env import DummyVecEnv

    if not isinstance(vec_env, DummyVecEnv):
        return None, f"the VecEnv is a {type(vec_env).__name__}, not a DummyVecEnv"
    if vec_env.num_envs != 1:
        return None, f"the compiled loop runs one environment, the VecEnv has {vec_env.num_envs}"
    world, reason = _compiled_world_of(vec_env.envs[0])
    if world is not None and not _pcg64.is_pcg64(world.rng):
        name = type(getattr(world.rng, "bit_generator", world.rng)).__name__
        return None, f"the environment's np_random draws from {name}; the compiled loop draws from PCG64 only"
    return world, reason


def _compiled_world_of(env: gym.Env) -> tuple[CompiledWorld | None, str]:
    pure = _pure_wrappers()
    while True:
        if type(env) is GridWorldEnv:
            return grid_world(env, observe=lambda p=env.positions: np.array([int(p[0])])), ""
        if type(env) is TabularCMDPEnv:
            return tabular_world(env), ""
        offer = getattr(type(env), "tripleqa_compiled_world", None)
        if offer is not None:
            world = env.tripleqa_compiled_world()
            if world is None:
                return None, f"{type(env).__name__} wraps an environment without compiled dynamics"
            return world, ""
        if isinstance(env, gym.wrappers.TimeLimit):
            if env._max_episode_steps is None:  # noqa: SLF001
                env = env.env
                continue
            return None, f"the environment has a time limit ({env._max_episode_steps} steps) that resets it"  # noqa: SLF001
        if isinstance(env, pure):
            env = env.env
            continue
        return None, f"{type(env).__name__} does not offer compiled dynamics (tripleqa_compiled_world)"


@jit
def _observe(world_state, view: int, n_world: int, n_learn: int, world_n_states: int, out) -> None:
    """The learner's states of the world's state into ``out[0]``: each agent's, or the joint index."""
    if view == VIEW_JOINT:
        index = 0
        radix = 1
        for j in range(n_world):
            index += world_state[j] * radix
            radix *= world_n_states
        out[0, 0] = index
    else:
        for j in range(n_learn):
            out[0, j] = world_state[j]


@functools.cache
def compiled_runner(kind: int, view: int, n_world: int, n_learn: int, m: int) -> Callable:
    """
    The compiled loop for one kind of world, view and size: ``run_compiled(...)`` (below).

    Each combination is compiled once (and cached on disk): with the numbers of world agents, learner
    agents and constraints as constants, the compiler unrolls the rule's loops over them (measured here:
    a single-agent step about 2.4 times faster than in a loop that reads them from the arrays' shapes,
    CTDE with 3 agents about 1.5 times). Each combination has a name of its own, hence its own files in numba's disk
    cache: processes compiling different combinations at once (parallel seeds) do not share an index.

    :param kind: ``WORLD_GRID`` or ``WORLD_TABULAR``
    :param view: ``VIEW_AGENTS`` or ``VIEW_JOINT``
    :param n_world: agents of the world
    :param n_learn: agents of the learner (tables)
    :param m: constraints
    """

    def run_compiled(
        q,
        q_hat,
        v_hat,
        g,
        g_hat,
        w_hat,
        counts,
        action_counts,
        virtual_queue,
        frame_acc,
        counters,
        stats,
        rho,
        hp,
        n_states,
        n_actions,
        reward_bounds,
        cost_bounds,
        work,
        alg_rng_state,
        n_steps: int,
        stop_at_frame_end: bool,
        progress,
        world_state,
        env_rng_state,
        world_n_states: int,
        world_n_actions: int,
        slip_prob: float,
        move,
        arrival_reward,
        arrival_cost,
        goal_state: int,
        start_states,
        homes,
        no_overlap: bool,
        cum_p,
        t_reward,
        t_cost,
        states,
        next_states,
        actions,
        uniforms,
        agent_rewards,
        agent_costs,
        world_actions,
        actual_actions,
        env_uniforms,
        world_rewards,
        world_costs,
        validate: bool,
    ) -> None:
        """
        Run up to ``n_steps`` steps of acting, stepping the world and learning.

        Per step: one uniform per learner agent from the learner's generator (as the per-step loop draws
        them), the world's uniforms from the environment's (grid: one per world agent; tabular: one), then
        :func:`core.select_actions` and :func:`core.process_transitions`. The two generators are given as
        their PCG64 states ``alg_rng_state`` and ``env_rng_state`` (:mod:`sb3_tripleqa._pcg64`), advanced in
        place (one array for both when the learner and the environment share a generator).

        ``progress`` (int64 (3,)) receives the steps done, the frames ended and the status (0, or an
        error code of :func:`core.process_transitions` for the last step, which was then not learned).
        It is written after every step so that an interrupted run can be accounted for.

        The last eleven arguments are scratch space (see :func:`world_runner`): the function allocates nothing.
        """
        progress[0] = 0
        progress[1] = 0
        progress[2] = 0
        for t in range(n_steps):
            # observe
            _observe(world_state, view, n_world, n_learn, world_n_states, states)
            # act
            for j in range(n_learn):
                uniforms[0, j] = _pcg64.next_double(alg_rng_state)
            status = core.select_actions(
                q_hat, g_hat, n_states, n_actions, virtual_queue, hp, states, uniforms, actions, 1, n_learn, m
            )
            if status < 0:
                progress[2] = status
                return
            if view == VIEW_JOINT:
                a = actions[0, 0]
                for j in range(n_world):
                    world_actions[j] = a % world_n_actions
                    a //= world_n_actions
            else:
                for j in range(n_world):
                    world_actions[j] = actions[0, j]
            # step the world
            if kind == WORLD_GRID:
                for j in range(n_world):
                    env_uniforms[j] = _pcg64.next_double(env_rng_state)
                world_step(
                    world_state,
                    world_actions,
                    env_uniforms,
                    slip_prob,
                    move,
                    arrival_reward,
                    arrival_cost,
                    goal_state,
                    start_states,
                    homes,
                    no_overlap,
                    actual_actions,
                    world_rewards,
                    world_costs,
                )
                if view == VIEW_JOINT:
                    total_r = 0.0
                    total_c = 0.0
                    for j in range(n_world):
                        total_r += world_rewards[j]
                        total_c += world_costs[j]
                    agent_rewards[0, 0] = np.float32(total_r)  # as a VecEnv delivers rewards
                    agent_costs[0, 0, 0] = total_c
                elif n_learn == 1:
                    agent_rewards[0, 0] = np.float32(world_rewards[0])  # as a VecEnv delivers rewards
                    agent_costs[0, 0, 0] = world_costs[0]
                else:  # per-agent rewards travel in info, in float64
                    for j in range(n_world):
                        agent_rewards[0, j] = world_rewards[j]
                        agent_costs[0, j, 0] = world_costs[j]
            else:
                s_next, reward = tabular_step(
                    world_state[0],
                    world_actions[0],
                    _pcg64.next_double(env_rng_state),
                    cum_p,
                    t_reward,
                    t_cost,
                    world_costs,
                )
                world_rewards[0] = reward
                agent_rewards[0, 0] = np.float32(reward)  # as a VecEnv delivers rewards
                for k in range(m):
                    agent_costs[0, 0, k] = world_costs[k]
                world_state[0] = s_next
            # learn
            _observe(world_state, view, n_world, n_learn, world_n_states, next_states)
            status = core.process_transitions(
                q,
                q_hat,
                v_hat,
                g,
                g_hat,
                w_hat,
                counts,
                action_counts,
                virtual_queue,
                frame_acc,
                counters,
                stats,
                rho,
                hp,
                n_states,
                n_actions,
                reward_bounds,
                cost_bounds,
                work,
                states,
                actions,
                agent_rewards,
                agent_costs,
                next_states,
                validate,
                1,
                n_learn,
                m,
            )
            if status < 0:
                progress[2] = status
                return
            progress[0] = t + 1
            progress[1] += status
            if status > 0 and stop_at_frame_end:
                return

    run_compiled.__qualname__ = f"run_compiled_kind{kind}_view{view}_world{n_world}_learn{n_learn}_m{m}"
    return jit(run_compiled)


class WorldRunner:
    """
    The compiled loop bound to the learner's arguments ``args`` (see ``TripleQA._process_args``) and a
    world: ``run(alg_rng, n_steps, stop_at_frame_end, progress)`` calls :func:`compiled_runner`'s
    ``run_compiled``. The checks, the choice of compiled code and the scratch space are done once here,
    so that the many short runs between frame ends and log points cost little in Python.

    :param args: the learner's arguments
    :param world: the world
    :param action_shape: the shape of one action of the environment's action space (``()`` for ``Discrete``)
    """

    def __init__(self, args: tuple, world: CompiledWorld, action_shape: tuple[int, ...] = ()) -> None:
        n_learn, m, n_world = len(args[14]), len(args[8]), len(world.state)
        if world.n_costs != m:
            raise ValueError(f"the world has {world.n_costs} cost signal(s) and the learner {m} constraint(s)")
        if world.scratch_rewards.shape != (1, n_learn) or world.scratch_costs.shape != (1, n_learn, m):
            world.scratch_rewards = np.zeros((1, n_learn))
            world.scratch_costs = np.zeros((1, n_learn, m))
        self.world = world
        self._args = args
        self._action_shape = action_shape
        self._run_compiled = compiled_runner(world.kind, world.view, n_world, n_learn, m)
        self._actions = np.zeros((1, n_learn), dtype=np.int64)
        self._world_rewards = np.zeros(n_world)
        self._world_costs = np.zeros(max(n_world, m))
        self._alg_state = np.zeros(_pcg64.STATE_SIZE, dtype=np.uint64)
        self._env_state = np.zeros(_pcg64.STATE_SIZE, dtype=np.uint64)
        self._world_args = (
            world.n_states,
            world.n_actions,
            world.slip_prob,
            world.move,
            world.arrival_reward,
            world.arrival_cost,
            world.goal_state,
            world.start_states,
            world.homes,
            world.no_overlap,
            world.cum_p,
            world.reward,
            world.cost,
            np.zeros((1, n_learn), dtype=np.int64),
            np.zeros((1, n_learn), dtype=np.int64),
            self._actions,
            np.zeros((1, n_learn)),
            world.scratch_rewards,
            world.scratch_costs,
            np.zeros(n_world, dtype=np.int64),
            np.zeros(n_world, dtype=np.int64),
            np.zeros(n_world),
            self._world_rewards,
            self._world_costs,
        )
        # The grid world's arrays are copies made for the loop; a tabular world's are the env's own tables,
        # which a callback could change between two runs: check those again each time.
        self._valid_once = world_signals_valid(world, args[16], args[17], n_learn)

    def __call__(
        self, alg_rng: np.random.Generator, n_steps: int, stop_at_frame_end: bool, progress: np.ndarray
    ) -> None:
        """
        Run up to ``n_steps`` steps (see :func:`compiled_runner`), drawing from the learner's generator
        ``alg_rng`` and the world's; both are advanced by the steps run, also when the run is interrupted.
        """
        world, args = self.world, self._args
        if not _pcg64.is_pcg64(alg_rng):
            raise ValueError(f"the compiled loop draws from PCG64 generators only; the learner's is {alg_rng!r}")
        if world.kind == WORLD_GRID:
            valid = self._valid_once
        else:
            valid = world_signals_valid(world, args[16], args[17], len(args[14]))
        shared = world.rng.bit_generator is alg_rng.bit_generator
        alg_state = self._alg_state
        env_state = alg_state if shared else self._env_state
        alg_full = _pcg64.read_state(alg_rng, alg_state)
        env_full = alg_full if shared else _pcg64.read_state(world.rng, env_state)

        def write_back() -> None:
            _pcg64.write_state(alg_rng, alg_state, alg_full)
            if not shared:
                _pcg64.write_state(world.rng, env_state, env_full)

        try:
            self._run_compiled(
                *args,
                alg_state,
                n_steps,
                stop_at_frame_end,
                progress,
                world.state,
                env_state,
                *self._world_args,
                not valid,
            )
        finally:
            # Written here, not in a helper: an interrupt can land at the entry of any Python function,
            # and one landing in write_back must leave it done.
            try:
                write_back()
            except BaseException:
                write_back()
                raise

    def step_locals(self) -> dict[str, Any]:
        """
        The step locals of the last step run, as the per-step loop gives them to callbacks (SB3's names
        and the VecEnv's shapes): ``new_obs``, ``rewards``, ``dones``, ``infos`` and ``actions``. (A run
        that stopped at a step it refused to learn, for a signal outside the bounds, leaves that step's.)
        """
        signals = self.world.step_signals or _single_agent_signals
        reward, info = signals(self._world_rewards, self._world_costs)
        info["TimeLimit.truncated"] = False  # as SB3's DummyVecEnv adds it
        return {
            "new_obs": self.world.observe(),
            "rewards": np.array([reward], dtype=np.float32),
            "dones": np.zeros(1, dtype=bool),
            "infos": [info],
            "actions": self._actions.reshape(1, *self._action_shape).copy(),
        }


def world_runner(args: tuple, world: CompiledWorld, action_shape: tuple[int, ...] = ()) -> WorldRunner:
    """The compiled loop bound to the learner's arguments and a world: a :class:`WorldRunner`."""
    return WorldRunner(args, world, action_shape)


def _single_agent_signals(rewards: np.ndarray, costs: np.ndarray) -> tuple[float, dict[str, Any]]:
    """A single-agent world's reward and ``info`` of a step (``GridWorldEnv``, one cost)."""
    return float(rewards[0]), {"cost": float(costs[0])}


def world_signals_valid(world: CompiledWorld, reward_bounds: np.ndarray, cost_bounds: np.ndarray, n_learn: int) -> bool:
    """
    Whether every reward and cost the world can produce lies in the learner's bounds, so that the
    compiled loop need not check each step (the learner's states are in range by construction).
    """
    if world.kind == WORLD_GRID:
        rewards, costs = world.arrival_reward, world.arrival_cost[None, :]
        # the joint view learns from the team's sums
        scale = len(world.state) if world.view == VIEW_JOINT else 1
    else:
        rewards, costs, scale = world.reward, world.cost.reshape(world.cost.shape[0], -1), 1
    if not (np.all(np.isfinite(rewards)) and np.all(np.isfinite(costs))):
        return False
    low, high = reward_bounds
    if scale * rewards.min() < low or scale * rewards.max() > high:
        return False
    for k in range(costs.shape[0]):
        if scale * costs[k].min() < cost_bounds[k, 0] or scale * costs[k].max() > cost_bounds[k, 1]:
            return False
    return True


def grid_world(
    env: Any,
    view: int = VIEW_AGENTS,
    observe: Callable[[], Any] | None = None,
    step_signals: Callable[[np.ndarray, np.ndarray], tuple[float, dict[str, Any]]] | None = None,
) -> CompiledWorld:
    """
    The compiled description of a grid-world environment (single or multi-agent).

    :param env: an environment with ``grid_map``, ``positions``, ``homes``, ``no_overlap`` and ``np_random``
    :param view: how the learner sees the agents
    :param observe: the observation of the Python environment now; default: a copy of the positions
    :param step_signals: see :class:`CompiledWorld`; default: for a multi-agent env (one with
        ``possible_agents``) the team reward and info of :class:`sb3_tripleqa.wrappers.PerAgentWrapper` and
        :class:`sb3_tripleqa.wrappers.JointSpaceWrapper`, else the single agent's
    """
    grid = env.grid_map
    if step_signals is None and hasattr(env, "possible_agents"):
        step_signals = functools.partial(_team_signals, list(env.possible_agents))
    return CompiledWorld(
        kind=WORLD_GRID,
        state=env.positions,
        rng=env.np_random,
        observe=observe if observe is not None else (lambda: env.positions.copy()),
        view=view,
        n_states=int(grid.n_states),
        n_actions=int(grid.n_actions),
        slip_prob=float(grid.slip_prob),
        goal_state=int(grid.goal_state),
        no_overlap=bool(env.no_overlap),
        move=np.array(grid.move, dtype=np.int64),
        arrival_reward=np.array(grid.arrival_reward, dtype=np.float64),
        arrival_cost=np.array(grid.arrival_cost, dtype=np.float64),
        start_states=np.array(grid.start_states, dtype=np.int64),
        homes=np.array(env.homes, dtype=np.int64),
        step_signals=step_signals,
    )


def _team_signals(agents: list[Any], rewards: np.ndarray, costs: np.ndarray) -> tuple[float, dict[str, Any]]:
    """A multi-agent grid world's team reward and ``info`` of a step, as the ParallelEnv wrappers give them."""
    from sb3_tripleqa.tripleqa import AGENT_COSTS_KEY, AGENT_REWARDS_KEY
    from sb3_tripleqa.wrappers import AGENT_INFOS_KEY

    n = len(agents)
    team_reward = team_cost = 0.0
    for r, c in zip(rewards[:n].tolist(), costs[:n].tolist(), strict=True):  # in agent order, as the wrappers sum
        team_reward += r
        team_cost += c
    return team_reward, {
        "cost": team_cost,
        AGENT_REWARDS_KEY: rewards[:n].copy(),
        AGENT_COSTS_KEY: costs[:n].copy(),
        AGENT_INFOS_KEY: {agent: {"cost": float(costs[i])} for i, agent in enumerate(agents)},
    }


def tabular_world(env: TabularCMDPEnv) -> CompiledWorld:
    """The compiled description of a :class:`sb3_tripleqa.envs.TabularCMDPEnv`."""
    return CompiledWorld(
        kind=WORLD_TABULAR,
        state=env.current_state,
        rng=env.np_random,
        observe=lambda: np.array([int(env.current_state[0])]),
        n_states=int(env.observation_space.n),
        n_actions=int(env.action_space.n),
        cum_p=env.cum_p,
        reward=env.reward_table,
        cost=env.cost_table,
        step_signals=functools.partial(_tabular_signals, int(env.cost_table.shape[0])),
    )


def _tabular_signals(m: int, rewards: np.ndarray, costs: np.ndarray) -> tuple[float, dict[str, Any]]:
    """A tabular CMDP's reward and ``info`` of a step, as :meth:`TabularCMDPEnv.step` gives them."""
    return float(rewards[0]), {"cost": float(costs[0]) if m == 1 else costs[:m].copy()}


# ---------------------------------------------------------------------------------------- callbacks
# The compiled loop returns to Python at frame ends, log points and callback periods. A callback can
# run on it when it only acts every `period` calls: SB3's CheckpointCallback (save_freq) and
# EvalCallback (eval_freq), the progress bar, sb3-tripleqa's own ConstraintLoggerCallback, and any
# callback with a `compiled_period` attribute. Between two of its calls, n_calls advances as if it
# had been called at every step, so that `callback.n_calls == model.num_timesteps` holds as on the
# per-step loop. When it is called, its locals hold the step locals of the last step, as the per-step
# loop gives them (`new_obs`, `rewards`, `dones`, `infos`, `actions`, shaped as the VecEnv's);
# the other steps' are not kept. Nothing is set on the callbacks but what SB3's protocol sets.

_NEVER = 2**62


def _leaves(callback: Any) -> list:
    from stable_baselines3.common.callbacks import CallbackList

    if isinstance(callback, CallbackList):
        return [leaf for child in callback.callbacks for leaf in _leaves(child)]
    return [callback]


def _period(leaf: Any) -> int | None:
    """The call period of a leaf callback, ``None`` for one that never needs a call, or -1: unsupported."""
    from stable_baselines3.common.callbacks import (
        CheckpointCallback,
        ConvertCallback,
        EvalCallback,
        ProgressBarCallback,
    )

    if isinstance(leaf, ProgressBarCallback):
        return None
    if isinstance(leaf, ConvertCallback) and leaf.callback is None:
        return None
    period = getattr(leaf, "compiled_period", None)
    if period is not None:
        return int(period)
    if isinstance(leaf, CheckpointCallback):
        return int(leaf.save_freq)
    if isinstance(leaf, EvalCallback):
        return int(leaf.eval_freq)
    return -1


def compiled_callback_reason(callback: Any) -> str:
    """``""`` when every callback can run on the compiled loop, else why not."""
    for leaf in _leaves(callback):
        period = _period(leaf)
        if period is not None and period < 1:
            return f"the callback {type(leaf).__name__} needs to be called at every step"
    return ""


def steps_to_next_call(callback: Any) -> int:
    """Steps until the next callback that must be called (its ``n_calls`` reaches its period)."""
    steps = _NEVER
    for leaf in _leaves(callback):
        period = _period(leaf)
        if period:
            steps = min(steps, period - leaf.n_calls % period)
    return steps


def advance_callbacks(
    callback: Any, done: int, num_timesteps: int, step_locals: Callable[[], dict[str, Any]] | None = None
) -> bool:
    """
    Account for ``done`` steps of the compiled loop: advance ``n_calls``, call what is due.

    :param callback: the callback (a ``CallbackList`` of leaves, or one)
    :param done: the steps run
    :param num_timesteps: the model's ``num_timesteps`` after them
    :param step_locals: the last step's locals (e.g. :meth:`WorldRunner.step_locals`), given to each
        callback called (``update_locals``) before it is called
    :return: whether every callback called asked to continue
    """
    return _advance(callback, done, num_timesteps, functools.cache(step_locals or dict))


def _advance(callback: Any, done: int, num_timesteps: int, step_locals: Callable[[], dict[str, Any]]) -> bool:
    from stable_baselines3.common.callbacks import CallbackList, ProgressBarCallback

    if isinstance(callback, CallbackList):
        callback.n_calls += done
        callback.num_timesteps = num_timesteps
        children = list(callback.callbacks)
        go_on = True
        for index, child in enumerate(children):
            try:
                go_on = _advance(child, done, num_timesteps, step_locals) and go_on
            except BaseException:
                for later in children[index + 1 :]:  # an interrupt in one callback: the others still count
                    for leaf in _leaves(later):
                        leaf.n_calls += done
                        leaf.num_timesteps = num_timesteps
                raise
        return go_on
    period = _period(callback)
    if isinstance(callback, ProgressBarCallback):
        callback.pbar.update(done)
    if period and (callback.n_calls + done) % period == 0:
        callback.n_calls += done - 1
        callback.update_locals(step_locals())
        return bool(callback.on_step())  # increments n_calls, sets num_timesteps
    callback.n_calls += done
    callback.num_timesteps = num_timesteps
    return True
