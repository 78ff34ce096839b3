"""The Triple-QA grid world as a gymnasium environment (the ``N = 1`` case of the world)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_tripleqa.envs.world import GridMap, agent_model, default_grid_map, render_ansi
from sb3_tripleqa.oracle import TabularCMDP

__all__ = ["GridWorldEnv"]


class GridWorldEnv(gym.Env[int, int]):
    """The constrained grid world of Triple-QA (Wei, Liu, Ying, AAAI 2022, Fig. 1).

    A continuing task: reach the goal as often as possible while keeping the long-run average
    cost of stepping on obstacles under a limit (0.15 per step).

    ================  ==========================================================================
    Action space      ``Discrete(4)``: 0 up, 1 down, 2 left, 3 right
    Observation space ``Discrete(100)``: the cell ``(row, col)`` as ``(row - 1) * 10 + (col - 1)``,
                      rows and columns ``1..10``, row 1 at the top
    Starting state    the home cell, (10, 6) (``home_index`` selects another start cell)
    Transitions       with probability 0.03 the action is replaced by a uniformly random one
                      (possibly the same); a move into the outer wall leaves the agent in place.
                      Arriving at the goal (1, 6) puts the agent back at its home cell
    Reward            of the cell arrived at: 1 for the goal, otherwise
                      ``0.1 * (1 - ||cell - goal||_2 / sqrt(106))``
    Cost              ``info["cost"]``: 1 for arriving on one of the 23 obstacles, else 0
    Cost limit        0.15, a long-run average per step (``grid_map.cost_limit``)
    Episode end       never: ``terminated`` and ``truncated`` are always ``False``; pass
                      ``max_episode_steps`` to ``gymnasium.make`` for finite evaluation episodes
    ================  ==========================================================================

    Map (``render_mode="ansi"``): ``X`` obstacle, ``G`` goal, ``S`` start cell, ``A`` the agent::

        ############
        #.X.X.GX...#
        #......X...#
        #...XXXX...#
        #...X.X.X..#
        #...X......#
        #X..XXX...X#
        #..........#
        #......XX.X#
        #.X......XX#
        #SSSSSASSSS#
        ############

    Randomness: each step draws exactly ``u = self.np_random.random(1)`` and calls
    :func:`~sb3_tripleqa.envs.world.world_step`, so a compiled loop that draws the same uniforms
    from the same generator reproduces the trajectory bit for bit.

    Attributes read by compiled loops: ``grid_map`` (:class:`~sb3_tripleqa.envs.world.GridMap`),
    ``positions`` (int64 ``(1,)``, the current state, updated in place), ``homes`` (int64 ``(1,)``),
    ``no_overlap`` (``False``).

    :param render_mode: ``None`` or ``"ansi"``
    :param grid_map: the map; ``None`` for the paper's map
    :param home_index: which start cell is the agent's home (index into ``grid_map.start_states``)
    """

    metadata = {"render_modes": ["ansi"], "render_fps": 4}

    def __init__(
        self,
        render_mode: str | None = None,
        grid_map: GridMap | None = None,
        home_index: int = 0,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.render_mode = render_mode
        self.grid_map = default_grid_map() if grid_map is None else grid_map
        if not 0 <= home_index < self.grid_map.max_agents:
            raise ValueError(f"home_index must be in [0, {self.grid_map.max_agents}), got {home_index}")
        self.home_index = home_index
        self.homes = np.array([self.grid_map.start_states[home_index]], dtype=np.int64)
        self.no_overlap = False
        self.positions = self.homes.copy()
        self.observation_space = spaces.Discrete(self.grid_map.n_states)
        self.action_space = spaces.Discrete(self.grid_map.n_actions)
        self.cost_limit = self.grid_map.cost_limit
        self._actions = np.zeros(1, dtype=np.int64)
        self._actual_actions = np.zeros(1, dtype=np.int64)
        self._rewards = np.zeros(1, dtype=np.float64)
        self._costs = np.zeros(1, dtype=np.float64)
        self.last_action: int | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[int, dict]:
        """Put the agent at its home cell.

        :param seed: seed of ``self.np_random``
        :param options: unused
        :return: the home state and an empty info dict
        """
        super().reset(seed=seed)
        self.positions[:] = self.homes
        self.last_action = None
        if self.render_mode == "ansi":
            self.render()
        return int(self.positions[0]), {}

    def step(self, action: int) -> tuple[int, float, bool, bool, dict[str, Any]]:
        """Move one step.

        :param action: 0 up, 1 down, 2 left, 3 right
        :return: ``(state, reward, False, False, {"cost": cost})``
        """
        a = int(action)
        if not 0 <= a < self.grid_map.n_actions:
            raise ValueError(f"action must be in [0, {self.grid_map.n_actions}), got {action!r}")
        self._actions[0] = a
        uniforms = self.np_random.random(1)
        self.grid_map.step(
            self.positions, self._actions, uniforms, self.homes, self.no_overlap,
            self._actual_actions, self._rewards, self._costs,
        )  # fmt: skip
        self.last_action = a
        return int(self.positions[0]), float(self._rewards[0]), False, False, {"cost": float(self._costs[0])}

    def render(self) -> str | None:
        """Text picture of the grid (``render_mode="ansi"``).

        :return: the picture, or ``None`` without a render mode
        """
        if self.render_mode is None:
            gym.logger.warn(
                "You are calling render method without specifying any render mode. "
                'Construct the env with render_mode="ansi".'
            )
            return None
        return render_ansi(self.grid_map, self.positions)

    def transition_model(self) -> TabularCMDP:
        """The exact model of this env, for :func:`~sb3_tripleqa.oracle.solve_cmdp`.

        :return: :func:`~sb3_tripleqa.envs.world.agent_model` of the map and home
        """
        return agent_model(self.grid_map, self.home_index)
