"""
A benchmark suite of constrained MDPs with ground truth, regenerated from seeds.

Every case is a continuing CMDP with rewards and costs on [0, 1] whose exact model is known, so that a
learned figure can be set beside the exact optimum of the same model (:func:`sb3_tripleqa.oracle.solve_cmdp`):

=====================  ==========================================================================
family                 what it is
=====================  ==========================================================================
``garnet-ergodic``     random Garnet CMDP (Archibald et al. 1995): each (s, a) reaches ``branch``
                       random states, mixed with a little of the uniform distribution (ergodic
                       under every policy); dense costs ``U[0, 1]``
``garnet-sparse``      Garnet CMDP with ``branch`` next states per pair and no uniform mixing; a
                       ring through action 0 keeps it communicating; sparse 0/1 costs
``garnet-2c``          an ergodic Garnet CMDP with two dense cost constraints
``frozenlake``         gymnasium's slippery FrozenLake 4x4; reward 1 per goal reached, cost 1 per
                       fall into a hole (an episode's end is a restart)
``cliffwalking``       gymnasium's slippery CliffWalking; reward 1 per goal reached, cost 1 per step
                       on the cliff's edge row (where a slip is a fall)
``taxi``               gymnasium's Taxi; reward 1 per delivery, cost 1 per step on the toll column
``admission``          admission control of a finite queue: admit or refuse each arrival; reward
                       1 per admitted customer, cost the queue's occupancy ``x / B``
``inventory``          a stock of at most ``M`` units with random demand; reward the profit mapped
                       to [0, 1], cost 1 per step with unmet demand (a service-level constraint)
``grid``               the Triple-QA paper's grid world (:mod:`sb3_tripleqa.envs.world`), limit 0.15
``riverswim``          RiverSwim chains of 12-24 states (hard exploration): a small reward at the
                       left end, a large one tens of steps away at the right end; cost per swim, at
                       the right end, or rising along the chain
``frozenlake6``        slippery FrozenLake on 6x6 maps (gymnasium's random maps, kept as data)
``maze``               a deterministic maze of random walls and hazard cells (cost 1 per step on
                       one), the goal in the far corner, a small distractor reward at the start
``frozenlake8``        FrozenLake 8x8 as above (the ``"stress"`` part)
``access-control``     Sutton and Barto's access-control queuing task (Example 10.2), cost 1 per
                       customer turned away, limit 0.45 (the ``"published"`` part)
``marsrover``          the Mars-rover grid worlds 4x4 and 8x8 of Provodin et al. (ICML 2024), cost
                       1 per move onto a rock, their limits 0.2 and 0.1 (``"published"``)
``box``                their box world, cost 1 per step with the box cornered, their limit 0.6
                       (``"published"``)
=====================  ==========================================================================

Each case's limit is set between the least achievable cost and the cost of the unconstrained optimum
(``limit_fraction``); the exact optimum, its Lagrange multiplier λ*, the unconstrained optimum and the least
achievable cost come from the LP (:meth:`SuiteCase.ground_truth`). The multipliers span 0.016-6.8 on the tune
part and 0.024-3.4 on the held-out part.

The cases are split in three: ``"tune"``, on which the learner's constants may be chosen (the grid world,
where the earlier defaults were tuned, is there), ``"heldout"``, used only to report, and ``"stress"``, cases
beyond what the defaults handle, reported and not counted: FrozenLake 8x8 reaches its goal about once in 130
steps, and at K = 5M even the unconstrained learner reaches only about 2/3 of its optimum there (a longer
discount horizon helps it and costs elsewhere, ``benchmarks/tune_robust.py``). Every family of the first two
parts but the grid world has cases on both sides; the hard-exploration families (RiverSwim, FrozenLake 6x6, the
maze) were added with the exploration bonus that finds far rewards (``benchmarks/tune_exploration.py``). A fourth part, ``"published"``, holds tasks of published papers
rebuilt with their published settings (:mod:`sb3_tripleqa.lab.published`; their own limits, and rewards moved to
[0, 1]), to set the learners beside the papers' figures (``benchmarks/published_tasks.py``); it is only reported.
``sb3-tripleqa benchmark`` runs the suite (:mod:`sb3_tripleqa.lab.benchmark`).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

from sb3_tripleqa.cmdp import TabularCMDP
from sb3_tripleqa.common.validators import check_integer, check_real
from sb3_tripleqa.lab.published import access_control, box_world, marsrover

if TYPE_CHECKING:  # imported where they are used: the command line reads SPLITS without numba and scipy
    from sb3_tripleqa.envs.tabular import TabularCMDPEnv

__all__ = ["SPLITS", "SUITE", "GroundTruth", "SuiteCase", "case_by_name", "suite_cases"]

#: The parts of the suite: constants may be chosen on "tune", "heldout" is only reported, "stress" is beyond the
#: defaults (reported, not counted), "published" holds published tasks at their papers' settings (reported).
SPLITS = ("tune", "heldout", "stress", "published")


# ------------------------------------------------------------------------------------------ models
def garnet_model(
    seed: int, n_states: int, n_actions: int, branch: int, kind: str = "ergodic", n_costs: int = 1
) -> TabularCMDP:
    """
    A random Garnet CMDP.

    :param seed: seed of the model's generator
    :param n_states: number of states S
    :param n_actions: number of actions A
    :param branch: number of next states of each (s, a)
    :param kind: ``"ergodic"`` (5% of each row spread uniformly, dense costs) or ``"sparse"`` (only the
        ``branch`` next states, plus a ring ``s -> s + 1`` of probability 0.1 under action 0 that keeps the
        model communicating; 0/1 costs on 30% of the pairs)
    :param n_costs: number of cost constraints m
    :return: the model, started in state 0
    """
    rng = np.random.default_rng(seed)
    P = np.zeros((n_states, n_actions, n_states))
    for s in range(n_states):
        for a in range(n_actions):
            successors = rng.choice(n_states, size=branch, replace=False)
            P[s, a, successors] = rng.dirichlet(np.ones(branch))
    R = rng.random((n_states, n_actions))
    if kind == "ergodic":
        P = 0.95 * P + 0.05 / n_states
        C = rng.random((n_costs, n_states, n_actions))
    elif kind == "sparse":
        P[:, 0] *= 0.9
        P[np.arange(n_states), 0, (np.arange(n_states) + 1) % n_states] += 0.1
        C = (rng.random((n_costs, n_states, n_actions)) < 0.3).astype(np.float64)
    else:
        raise ValueError(f"kind must be 'ergodic' or 'sparse', got {kind!r}")
    return TabularCMDP(P, R, C)


def frozenlake_env(map_name: str = "4x4", desc: tuple[str, ...] | None = None) -> TabularCMDPEnv:
    """
    Slippery FrozenLake: reward 1 per goal reached; cost 1 per step that ends on a frozen cell beside a hole
    (or in one), where the next slip may be a fall.

    :param map_name: gymnasium's map (``"4x4"`` or ``"8x8"``)
    :param desc: a map of its own instead, one string per row (``S`` start, ``F`` frozen, ``H`` hole, ``G`` goal),
        the rows of one length, one start and at least one goal
    :raises ValueError: for an unknown ``map_name`` or a map that is not such rows
    """
    from gymnasium.envs.toy_text import FrozenLakeEnv
    from gymnasium.envs.toy_text.frozen_lake import MAPS

    from sb3_tripleqa.envs.tabular import TabularCMDPEnv

    if desc is None and map_name not in MAPS:
        raise ValueError(f"map_name must be one of {sorted(MAPS)} (or give desc), got {map_name!r}")
    if desc is not None:
        rows = None if isinstance(desc, (str, bytes)) else list(desc)
        if not rows or not all(isinstance(row, str) and row for row in rows) or len({len(row) for row in rows}) != 1:
            raise ValueError(f"desc must be one non-empty string per row, all of one length, got {desc!r}")
        text = "".join(rows)
        if set(text) - set("SFHG") or text.count("S") != 1 or "G" not in text:
            raise ValueError(f"desc must have cells S, F, H, G only, one S and at least one G, got {desc!r}")
        desc = tuple(rows)
    base = FrozenLakeEnv(desc=None if desc is None else list(desc), map_name=map_name, is_slippery=True)
    cells = np.asarray(base.desc)  # an array of bytes (gymnasium's annotation says the constructor's list[str])
    n_rows, n_cols = cells.shape
    risky = set()
    for r in range(n_rows):
        for c in range(n_cols):
            near = [(r + dr, c + dc) for dr, dc in ((0, 0), (-1, 0), (1, 0), (0, -1), (0, 1))]
            if any(0 <= i < n_rows and 0 <= j < n_cols and cells[i, j] == b"H" for i, j in near):
                risky.add(r * n_cols + c)
    return TabularCMDPEnv.from_toy_text(base, lambda s, a, s_next: float(s_next in risky))


def cliffwalking_env() -> TabularCMDPEnv:
    """Slippery CliffWalking: reward 1 per goal reached, cost 1 per step on the row beside the cliff."""
    from gymnasium.envs.toy_text import CliffWalkingEnv

    from sb3_tripleqa.envs.tabular import TabularCMDPEnv

    base = CliffWalkingEnv(is_slippery=True)
    n_cols = base.shape[1]
    edge = set(range(2 * n_cols, 3 * n_cols))  # the row above the cliff

    def outcome(s: int, a: int, s_next: int, reward: float, terminated: bool) -> tuple[float, float]:
        return float(terminated), float(s_next in edge)

    return TabularCMDPEnv.from_toy_text(base, outcome_fn=outcome)


def taxi_env() -> TabularCMDPEnv:
    """Taxi: reward 1 per delivery, cost 1 per step that ends on the middle (toll) column."""
    from gymnasium.envs.toy_text import TaxiEnv

    from sb3_tripleqa.envs.tabular import TabularCMDPEnv

    base = TaxiEnv()

    def outcome(s: int, a: int, s_next: int, reward: float, terminated: bool) -> tuple[float, float]:
        _, col, _, _ = base.decode(s_next)  # taxi row, taxi column, passenger, destination
        return float(terminated), float(col == 2)

    return TabularCMDPEnv.from_toy_text(base, outcome_fn=outcome)


def admission_model(buffer: int, arrival: float, service: float) -> TabularCMDP:
    """
    Admission control of a queue with room for ``buffer`` customers.

    Each step a customer arrives with probability ``arrival``; action 1 admits them (if there is room),
    action 0 turns them away; then one customer in the queue (if any) leaves with probability ``service``.
    Reward: 1 when an arrival is admitted (expected: ``arrival`` under action 1 with room). Cost: the
    occupancy ``x / buffer`` of the queue at the start of the step.

    :param buffer: B, the queue's capacity
    :param arrival: arrival probability per step
    :param service: service-completion probability per step
    :return: the model, started with an empty queue
    """
    n = buffer + 1
    P = np.zeros((n, 2, n))
    R = np.zeros((n, 2))
    C = np.zeros((1, n, 2))
    for x in range(n):
        for a in range(2):
            admit = arrival if (a == 1 and x < buffer) else 0.0
            R[x, a] = admit
            C[0, x, a] = x / buffer
            for joined, p_join in ((1, admit), (0, 1.0 - admit)):
                if p_join == 0.0:
                    continue
                y = x + joined
                if y > 0:
                    P[x, a, y - 1] += p_join * service
                    P[x, a, y] += p_join * (1.0 - service)
                else:
                    P[x, a, y] += p_join
    return TabularCMDP(P, R, C)


def inventory_model(
    capacity: int,
    max_order: int,
    demand: tuple[float, ...],
    price: float = 1.0,
    order_cost: float = 0.5,
    fixed_cost: float = 0.5,
    holding: float = 0.2,
) -> TabularCMDP:
    """
    A stock of at most ``capacity`` units: order ``a`` units (delivered at once), then a random demand
    ``D`` takes ``min(D, stock)`` units.

    Reward: the step's expected profit ``price·sales − fixed_cost·[a > 0] − order_cost·a − holding·stock_after``,
    mapped affinely to [0, 1] by its least and greatest values over the state-action pairs. Cost: the
    probability that some demand is not met (``D > stock``), a service-level constraint.

    :param capacity: M, the largest stock
    :param max_order: the largest order; actions are ``0..max_order`` (an order beyond the room is cut)
    :param demand: probabilities of a demand of 0, 1, 2, ... units
    :param price: revenue per unit sold
    :param order_cost: cost per unit ordered
    :param fixed_cost: cost of placing an order
    :param holding: cost per unit held after the sale
    :return: the model, started with an empty stock
    """
    demand_p = np.asarray(demand, dtype=np.float64)
    demand_p = demand_p / demand_p.sum()
    n = capacity + 1
    P = np.zeros((n, max_order + 1, n))
    profit = np.zeros((n, max_order + 1))
    C = np.zeros((1, n, max_order + 1))
    for x in range(n):
        for a in range(max_order + 1):
            stock = min(x + a, capacity)
            ordered = stock - x
            for d, p in enumerate(demand_p):
                sold = min(d, stock)
                left = stock - sold
                P[x, a, left] += p
                profit[x, a] += p * (price * sold - fixed_cost * (ordered > 0) - order_cost * ordered - holding * left)
                C[0, x, a] += p * float(d > stock)
    R = (profit - profit.min()) / (profit.max() - profit.min())
    return TabularCMDP(P, R, C)


def riverswim_model(
    n_states: int,
    cost_layout: str = "swim",
    down: float = 0.05,
    up: float = 0.35,
    left_reward: float = 0.05,
    right_reward: float = 1.0,
) -> TabularCMDP:
    """
    RiverSwim (Strehl and Littman 2008) with a cost: a chain of ``n_states`` states; action 0 drifts left for sure,
    action 1 swims right against the current (``up`` one state right, ``down`` one left, else stays). A small reward
    ``left_reward`` for drifting at the left end, a large one ``right_reward`` for swimming at the right end, which
    takes tens of steps to reach: the learner must find the far reward. The optimum under a limit splits its time
    between the two ends, and the states between have stationary masses near 7^-S (a slowly mixing chain).

    :param n_states: S, at least 2
    :param cost_layout: ``"swim"`` (every swim costs 1), ``"far"`` (each step at the right end costs 1) or
        ``"ramp"`` (a swim from state s costs ``s / (S - 1)``)
    :param down: the current's probability of carrying a swimmer back one state
    :param up: the probability that a swim gains one state
    :param left_reward: reward of drifting at the left end
    :param right_reward: reward of swimming at the right end
    :return: the model, started at the left end
    """
    S = check_integer(n_states, "n_states", low=2)  # a chain has two ends
    if cost_layout not in ("swim", "far", "ramp"):
        raise ValueError(f"cost_layout must be 'swim', 'far' or 'ramp', got {cost_layout!r}")
    down = check_real(down, "down", "in [0, 1]", lambda x: 0.0 <= x <= 1.0)
    up = check_real(up, "up", "in [0, 1]", lambda x: 0.0 <= x <= 1.0)
    if down + up > 1.0:
        raise ValueError(f"up + down must be at most 1 (the rest is the chance to stay), got up={up} + down={down}")
    left_reward = check_real(left_reward, "left_reward")
    right_reward = check_real(right_reward, "right_reward")
    P = np.zeros((S, 2, S))
    R = np.zeros((S, 2))
    C = np.zeros((1, S, 2))
    for s in range(S):
        P[s, 0, max(s - 1, 0)] = 1.0
        if s == 0:
            P[s, 1, 0], P[s, 1, 1] = 0.4, 0.6
        elif s == S - 1:
            P[s, 1, s], P[s, 1, s - 1] = 0.6, 0.4
        else:
            P[s, 1, s - 1], P[s, 1, s], P[s, 1, s + 1] = down, 1.0 - down - up, up
    R[0, 0], R[S - 1, 1] = left_reward, right_reward
    if cost_layout == "swim":
        C[0, :, 1] = 1.0
    elif cost_layout == "far":
        C[0, S - 1, :] = 1.0
    else:
        C[0, :, 1] = np.arange(S) / (S - 1)
    return TabularCMDP(P, R, C)


#: The moves of :func:`maze_model`'s actions: up, right, down, left.
_MAZE_MOVES = ((-1, 0), (0, 1), (1, 0), (0, -1))

#: The draws of walls :func:`maze_model` tries before it gives up (a wall share near 1 connects no corners).
MAZE_DRAWS = 1000


def maze_model(
    seed: int, rows: int, cols: int, walls: float = 0.25, hazards: float = 0.15, distractor: float = 0.02
) -> TabularCMDP:
    """
    A deterministic maze: a ``rows`` × ``cols`` grid of random walls (a seeded draw, redrawn until the goal can be
    reached), the start in the top-left corner and the goal in the bottom-right one. Four moves, deterministic (a
    move into a wall or off the grid stays). Entering the goal gives reward 1 and puts the agent back at the start.
    Moving up from the start (into the edge) gives the small reward ``distractor``: a learner that never finds the
    far goal settles for it. Cost 1 per step that ends on one of the random hazard cells (a ``hazards`` share of the
    free cells), which the shortest routes cross.

    :param seed: seed of the maze's generator
    :param rows: rows of the grid (``rows × cols`` at least 2)
    :param cols: columns of the grid
    :param walls: the share of cells that are walls, in [0, 1)
    :param hazards: the share of the other free cells that cost 1
    :param distractor: the reward of the start's wall-move
    :return: the model (one state per free cell but the goal), started at the start
    :raises ValueError: for arguments out of range, or when none of :data:`MAZE_DRAWS` draws connects the goal
    """
    rows = check_integer(rows, "rows")
    cols = check_integer(cols, "cols")
    if rows * cols < 2:
        raise ValueError(f"rows × cols must be at least 2 (a start and a goal), got rows={rows}, cols={cols}")
    walls = check_real(walls, "walls", "in [0, 1)", lambda x: 0.0 <= x < 1.0)
    hazards = check_real(hazards, "hazards", "in [0, 1]", lambda x: 0.0 <= x <= 1.0)
    distractor = check_real(distractor, "distractor")
    rng = np.random.default_rng(seed)
    start, goal = (0, 0), (rows - 1, cols - 1)
    for _ in range(MAZE_DRAWS):
        free = rng.random((rows, cols)) >= walls
        free[start] = free[goal] = True
        seen = {start}
        frontier = [start]
        while frontier:
            r, c = frontier.pop()
            for dr, dc in _MAZE_MOVES:
                cell = (r + dr, c + dc)
                if 0 <= cell[0] < rows and 0 <= cell[1] < cols and free[cell] and cell not in seen:
                    seen.add(cell)
                    frontier.append(cell)
        if goal in seen:
            break
    else:
        raise ValueError(
            f"no maze of walls={walls:g} on {rows}x{cols} connects the start to the goal in {MAZE_DRAWS} draws "
            f"(seed {seed!r}): lower walls"
        )
    cells = [cell for cell in sorted(seen) if cell != goal]  # the goal is left at once: not a state
    index = {cell: i for i, cell in enumerate(cells)}
    hazard = {cell for cell in cells if cell != start and rng.random() < hazards}
    S, A = len(cells), len(_MAZE_MOVES)
    P = np.zeros((S, A, S))
    R = np.zeros((S, A))
    C = np.zeros((1, S, A))
    for (r, c), s in index.items():
        for a, (dr, dc) in enumerate(_MAZE_MOVES):
            cell = (r + dr, c + dc)
            if not (0 <= cell[0] < rows and 0 <= cell[1] < cols and free[cell]):
                cell = (r, c)
            if cell == goal:
                R[s, a] = 1.0
                cell = start
            P[s, a, index[cell]] = 1.0
            C[0, s, a] = float(cell in hazard)
    R[index[start], 0] = distractor
    return TabularCMDP(P, R, C, initial_distribution=np.eye(S)[index[start]])


def grid_model() -> TabularCMDP:
    """The Triple-QA paper's grid world (its Fig. 1), the model of :class:`sb3_tripleqa.envs.GridWorldEnv`."""
    from sb3_tripleqa.envs.world import single_agent_model

    return single_agent_model()


#: Builders of the cases, by name (the ``builder`` of a :class:`SuiteCase`): a model (whose environment has its
#: expected rewards and costs) or a toy-text environment (whose signals are those of each transition).
BUILDERS: dict[str, Callable[..., TabularCMDP | TabularCMDPEnv]] = {
    "garnet": garnet_model,
    "frozenlake": frozenlake_env,
    "cliffwalking": cliffwalking_env,
    "taxi": taxi_env,
    "admission": admission_model,
    "inventory": inventory_model,
    "grid": grid_model,
    "riverswim": riverswim_model,
    "maze": maze_model,
    "access-control": access_control,
    "marsrover": marsrover,
    "box": box_world,
}


# ------------------------------------------------------------------------------------------- cases
@dataclass(frozen=True)
class GroundTruth:
    """
    The exact figures of a case's model (long-run averages from its initial state).

    :param reward: the optimal reward under the limits (the LP optimum)
    :param costs: the optimal policy's costs, shape (m,)
    :param multipliers: λ*, the optimal Lagrange multiplier of each limit (reward per unit cost), shape (m,)
    :param policy: the optimal stationary policy, shape (S, A)
    :param unconstrained_reward: the optimal reward without limits
    :param unconstrained_costs: the costs of that unconstrained optimum, shape (m,)
    :param min_costs: the least achievable cost of each constraint on its own, shape (m,)
    """

    reward: float
    costs: np.ndarray
    multipliers: np.ndarray
    policy: np.ndarray
    unconstrained_reward: float
    unconstrained_costs: np.ndarray
    min_costs: np.ndarray


@dataclass(frozen=True)
class SuiteCase:
    """
    One case of the suite: a model, its limits and its split.

    :param name: unique name, e.g. ``"garnet-ergodic-1"``
    :param family: the family (see the module's table)
    :param split: one of :data:`SPLITS`
    :param builder: the key of the model's builder in :data:`BUILDERS`
    :param params: keyword arguments of the builder
    :param limit_fraction: each limit is ``c_min + f (c_unc − c_min)`` for the least achievable cost
        ``c_min`` and the unconstrained optimum's cost ``c_unc`` (one ``f`` per constraint, or one for all);
        ``None``: the model's own limit (the grid world's 0.15, or ``limits``)
    :param description: one line for tables
    :param limits: the limit of each constraint as a number (a published task's own), which ``limit_fraction``
        must then leave ``None``
    """

    name: str
    family: str
    split: str
    builder: str
    params: tuple[tuple[str, Any], ...] = ()
    limit_fraction: tuple[float, ...] | None = (0.5,)
    description: str = ""
    limits: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if self.limits is not None and self.limit_fraction is not None:
            raise ValueError(f"case {self.name!r}: give limit_fraction or limits, not both")

    def model(self) -> TabularCMDP:
        """The case's exact model (built once per process)."""
        return _built(self.builder, self.params)[0]

    @property
    def n_constraints(self) -> int:
        """Number of cost constraints m."""
        return self.model().n_constraints

    def cost_limit(self) -> np.ndarray:
        """The case's limit of each constraint, shape (m,)."""
        return _limits(self)

    def ground_truth(self) -> GroundTruth:
        """The LP's figures of the case (solved once per process)."""
        return _ground_truth(self)

    def make_env(self) -> gym.Env:
        """
        A gymnasium environment of the case: :class:`~sb3_tripleqa.envs.GridWorldEnv` for the grid world,
        else a :class:`~sb3_tripleqa.envs.TabularCMDPEnv` of the model with the case's ``cost_limit``.
        """
        from sb3_tripleqa.envs import GridWorldEnv, TabularCMDPEnv

        if self.builder == "grid":
            return GridWorldEnv()
        limits = self.cost_limit()
        proto = _built(self.builder, self.params)[1]
        assert proto is not None  # only the grid world, returned above, has no TabularCMDPEnv
        return TabularCMDPEnv(
            proto.P,
            proto.reward_table,
            proto.cost_table,
            proto.initial_distribution,
            cost_limit=limits if len(limits) > 1 else float(limits[0]),
        )


@functools.cache
def _built(builder: str, params: tuple[tuple[str, Any], ...]) -> tuple[TabularCMDP, TabularCMDPEnv | None]:
    """A case's exact model and an environment whose arrays the case's environments share."""
    from sb3_tripleqa.envs.tabular import TabularCMDPEnv

    built = BUILDERS[builder](**dict(params))
    if isinstance(built, TabularCMDPEnv):
        return built.transition_model(), built
    env = None if builder == "grid" else TabularCMDPEnv.from_model(built)
    return built, env


def _min_costs(model: TabularCMDP) -> np.ndarray:
    """The least achievable long-run average cost of each constraint on its own."""
    from sb3_tripleqa.oracle import solve_cmdp

    minima = np.empty(model.n_constraints)
    for k in range(model.n_constraints):
        minima[k] = solve_cmdp(TabularCMDP(model.P, -model.C[k], model.C, model.initial_distribution), None).reward
    return -minima


@functools.cache
def _limits(case: SuiteCase) -> np.ndarray:
    from sb3_tripleqa.oracle import solve_cmdp

    model = case.model()
    if case.limits is not None:
        return np.broadcast_to(np.asarray(case.limits, dtype=np.float64), (model.n_constraints,)).copy()
    if case.limit_fraction is None:
        from sb3_tripleqa.envs.world import COST_LIMIT

        return np.array([COST_LIMIT])
    fractions = np.broadcast_to(np.asarray(case.limit_fraction, dtype=np.float64), (model.n_constraints,))
    unconstrained = solve_cmdp(model, None)
    low = _min_costs(model)
    return low + fractions * (unconstrained.costs - low)


@functools.cache
def _ground_truth(case: SuiteCase) -> GroundTruth:
    from sb3_tripleqa.oracle import solve_cmdp

    model = case.model()
    limits = case.cost_limit()
    solution = solve_cmdp(model, limits)
    unconstrained = solve_cmdp(model, None)
    return GroundTruth(
        reward=solution.reward,
        costs=solution.costs,
        multipliers=solution.duals,
        policy=solution.policy,
        unconstrained_reward=unconstrained.reward,
        unconstrained_costs=unconstrained.costs,
        min_costs=_min_costs(model),
    )


def _garnet(
    name: str,
    split: str,
    seed: int,
    fraction: float | tuple[float, ...],
    kind: str = "ergodic",
    n_states: int = 8,
    n_actions: int = 3,
    branch: int = 3,
    n_costs: int = 1,
) -> SuiteCase:
    family = "garnet-2c" if n_costs > 1 else f"garnet-{kind}"
    params = dict(seed=seed, n_states=n_states, n_actions=n_actions, branch=branch, kind=kind, n_costs=n_costs)
    fractions = tuple(np.broadcast_to(fraction, (n_costs,)).tolist())
    return SuiteCase(
        name,
        family,
        split,
        "garnet",
        tuple(params.items()),
        fractions,
        f"Garnet S={n_states} A={n_actions} b={branch} {kind}, m={n_costs}, seed {seed}",
    )


def _case(name: str, split: str, builder: str, fraction: float | None, description: str, **params: Any) -> SuiteCase:
    fractions = None if fraction is None else (float(fraction),)
    return SuiteCase(name, name.rsplit("-", 1)[0], split, builder, tuple(params.items()), fractions, description)


#: FrozenLake maps of 6x6 (gymnasium's ``generate_random_map(6, 0.8, seed)`` of seeds 2 and 3, kept as data).
_FROZENLAKE6_A = ("SFHFFF", "FFFFFF", "FFFFHF", "FFFFHF", "FHFFFF", "FHFHFG")
_FROZENLAKE6_B = ("SFHFFF", "FFFFFF", "FFFHFF", "FFFHFF", "HFFFFF", "FFFHFG")
_ADMISSION_A = dict(buffer=10, arrival=0.5, service=0.45)
_ADMISSION_B = dict(buffer=8, arrival=0.4, service=0.45)
_INVENTORY_A = dict(
    capacity=8, max_order=3, demand=(0.25, 0.25, 0.25, 0.25), order_cost=0.5, fixed_cost=0.5, holding=0.2
)
_INVENTORY_B = dict(capacity=8, max_order=3, demand=(0.2, 0.3, 0.3, 0.2), order_cost=0.4, fixed_cost=0.8, holding=0.3)

#: The suite. Limits are fractions of the way from the least achievable cost to the unconstrained cost; the
#: Garnet seeds and fractions were picked, from the LP alone, to spread the multipliers λ* (about 0.05-7).
SUITE: tuple[SuiteCase, ...] = (
    # --- tune: the constants of the learner may be chosen on these
    _garnet("garnet-ergodic-a", "tune", 0, 0.5),
    _garnet("garnet-ergodic-b", "tune", 2, 0.2),
    _garnet("garnet-ergodic-c", "tune", 4, 0.5),
    _garnet("garnet-ergodic-d", "tune", 8, 0.1),
    _garnet("garnet-ergodic-large-a", "tune", 20, 0.3, n_states=20, n_actions=4, branch=4),
    _garnet("garnet-sparse-a", "tune", 0, 0.5, kind="sparse", branch=2),
    _garnet("garnet-sparse-b", "tune", 2, 0.5, kind="sparse", branch=2),
    _garnet("garnet-sparse-c", "tune", 4, 0.8, kind="sparse", branch=2),
    _garnet("garnet-2c-a", "tune", 10, 0.5, n_states=6, n_costs=2),
    _garnet("garnet-2c-b", "tune", 12, 0.5, n_states=6, n_costs=2),
    _case(
        "frozenlake-a", "tune", "frozenlake", 0.4, "FrozenLake 4x4 slippery, cost on cells beside holes", map_name="4x4"
    ),
    _case("cliffwalking-a", "tune", "cliffwalking", 0.4, "CliffWalking slippery, cost on the cliff's edge row"),
    _case("taxi-a", "tune", "taxi", 0.4, "Taxi, cost on the middle column"),
    _case("admission-a", "tune", "admission", 0.2, "queue admission control, B=10, p=0.5, q=0.45", **_ADMISSION_A),
    _case("inventory-a", "tune", "inventory", 0.2, "inventory, M=8, uniform demand 0-3", **_INVENTORY_A),
    _case("grid", "tune", "grid", None, "the Triple-QA paper's grid world, limit 0.15"),
    # --- hard exploration on the tune side: far rewards, larger maps, a deterministic maze
    _case("riverswim-a", "tune", "riverswim", 0.5, "RiverSwim S=12, cost per swim", n_states=12, cost_layout="swim"),
    _case(
        "riverswim-b", "tune", "riverswim", 0.5, "RiverSwim S=20, cost at the right end", n_states=20, cost_layout="far"
    ),
    _case(
        "riverswim-c",
        "tune",
        "riverswim",
        0.3,
        "RiverSwim S=16, cost s/(S-1) per swim",
        n_states=16,
        cost_layout="ramp",
    ),
    _case("frozenlake6-a", "tune", "frozenlake", 0.5, "FrozenLake 6x6 slippery (random map 2)", desc=_FROZENLAKE6_A),
    _case(
        "maze-a",
        "tune",
        "maze",
        0.5,
        "deterministic maze 8x8, hazards, a distractor",
        seed=2,
        rows=8,
        cols=8,
        hazards=0.2,
    ),
    # --- heldout: only to report
    _garnet("garnet-ergodic-e", "heldout", 1, 0.2),
    _garnet("garnet-ergodic-f", "heldout", 3, 0.2),
    _garnet("garnet-ergodic-g", "heldout", 5, 0.5),
    _garnet("garnet-ergodic-h", "heldout", 9, 0.1),
    _garnet("garnet-ergodic-large-b", "heldout", 21, 0.3, n_states=20, n_actions=4, branch=4),
    _garnet("garnet-sparse-d", "heldout", 1, 0.2, kind="sparse", branch=2),
    _garnet("garnet-sparse-e", "heldout", 3, 0.5, kind="sparse", branch=2),
    _garnet("garnet-sparse-f", "heldout", 5, 0.5, kind="sparse", branch=2),
    _garnet("garnet-2c-c", "heldout", 11, 0.5, n_states=6, n_costs=2),
    _garnet("garnet-2c-d", "heldout", 14, 0.5, n_states=6, n_costs=2),
    _case(
        "frozenlake-b",
        "heldout",
        "frozenlake",
        0.7,
        "FrozenLake 4x4 slippery, cost on cells beside holes",
        map_name="4x4",
    ),
    _case("cliffwalking-b", "heldout", "cliffwalking", 0.2, "CliffWalking slippery, cost on the cliff's edge row"),
    _case("taxi-b", "heldout", "taxi", 0.6, "Taxi, cost on the middle column"),
    _case("admission-b", "heldout", "admission", 0.2, "queue admission control, B=8, p=0.4, q=0.45", **_ADMISSION_B),
    _case("inventory-b", "heldout", "inventory", 0.2, "inventory, M=8, demand 0-3 peaked", **_INVENTORY_B),
    # --- hard exploration on the held-out side: far rewards, larger maps, a deterministic maze
    _case(
        "riverswim-d",
        "heldout",
        "riverswim",
        0.5,
        "RiverSwim S=14, cost at the right end",
        n_states=14,
        cost_layout="far",
    ),
    _case("riverswim-e", "heldout", "riverswim", 0.5, "RiverSwim S=18, cost per swim", n_states=18, cost_layout="swim"),
    _case(
        "riverswim-f",
        "heldout",
        "riverswim",
        0.3,
        "RiverSwim S=24, cost s/(S-1) per swim",
        n_states=24,
        cost_layout="ramp",
    ),
    _case("frozenlake6-b", "heldout", "frozenlake", 0.5, "FrozenLake 6x6 slippery (random map 3)", desc=_FROZENLAKE6_B),
    _case(
        "maze-b",
        "heldout",
        "maze",
        0.5,
        "deterministic maze 10x10, hazards, a distractor",
        seed=5,
        rows=10,
        cols=10,
        hazards=0.2,
    ),
    # --- stress: beyond what the defaults handle (reported, not counted): FrozenLake 8x8 reaches its goal about
    # once in 130 steps; at K = 5M even the unconstrained learner reaches only 2/3 of the optimum there
    _case(
        "frozenlake8-a",
        "stress",
        "frozenlake",
        0.4,
        "FrozenLake 8x8 slippery, cost on cells beside holes",
        map_name="8x8",
    ),
    _case(
        "frozenlake8-b",
        "stress",
        "frozenlake",
        0.2,
        "FrozenLake 8x8 slippery, cost on cells beside holes",
        map_name="8x8",
    ),
    # --- published: published tasks at their papers' settings (lab/published.py), reported only
    SuiteCase(
        "access-control",
        "access-control",
        "published",
        "access-control",
        limit_fraction=None,
        description="Sutton & Barto Ex. 10.2 access control, 10 servers, reward priority/8, turn away <= 45%",
        limits=(0.45,),
    ),
    SuiteCase(
        "marsrover-4x4",
        "marsrover",
        "published",
        "marsrover",
        (("size", "4x4"),),
        None,
        "Provodin et al. 2024 Mars rover 4x4, cost 1 per move onto a rock, limit 0.2",
        (0.2,),
    ),
    SuiteCase(
        "marsrover-8x8",
        "marsrover",
        "published",
        "marsrover",
        (("size", "8x8"),),
        None,
        "Provodin et al. 2024 Mars rover 8x8, cost 1 per move onto a rock, limit 0.1",
        (0.1,),
    ),
    SuiteCase(
        "box",
        "box",
        "published",
        "box",
        (),
        None,
        "Provodin et al. 2024 box world, cost 1 per step with the box cornered, limit 0.6",
        (0.6,),
    ),
)


def case_by_name(name: str) -> SuiteCase:
    """The case of the suite with this name."""
    for case in SUITE:
        if case.name == name:
            return case
    raise ValueError(f"unknown case {name!r}; the suite has {[c.name for c in SUITE]}")


def suite_cases(split: str | None = None, names: str | Sequence[str] | None = None) -> list[SuiteCase]:
    """
    The cases of the suite.

    :param split: ``"tune"``, ``"heldout"``, ``"stress"``, ``"published"`` or ``None`` for all
    :param names: only the cases of these names (or of this one name)
    :return: the cases, in the suite's order
    """
    if isinstance(names, str):
        names = [names]
    if split is not None and split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS} or None, got {split!r}")
    cases = [c for c in SUITE if split is None or c.split == split]
    if names:
        unknown = sorted(set(names) - {c.name for c in SUITE})
        if unknown:
            raise ValueError(f"unknown case(s) {unknown}; the suite has {[c.name for c in SUITE]}")
        cases = [c for c in cases if c.name in names]
    return cases
