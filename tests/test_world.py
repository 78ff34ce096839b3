"""The one world definition: map, compiled dynamics, transition models."""

import math

import numpy as np
import pytest

from sb3_tripleqa.envs.world import (
    DOWN,
    GOAL,
    LEFT,
    OBSTACLES,
    RIGHT,
    START_CELLS,
    UP,
    GridMap,
    agent_model,
    apply_moves,
    decode_joint_action,
    decode_joint_state,
    default_grid_map,
    encode_joint_action,
    encode_joint_state,
    joint_model,
    sample_actual_actions,
    single_agent_model,
    world_step,
)

GM = default_grid_map()


def _apply(positions, actual, homes, no_overlap, gm=GM):
    positions = np.array(positions, dtype=np.int64)
    actual = np.array(actual, dtype=np.int64)
    homes = np.array(homes, dtype=np.int64)
    rewards = np.zeros(len(positions))
    costs = np.zeros(len(positions))
    apply_moves(gm.arrays(homes, no_overlap), positions, actual, rewards, costs)
    return positions, rewards, costs


def test_map_constants():
    assert GM.n_states == 100 and GM.n_actions == 4
    assert len(OBSTACLES) == 23 and len(set(OBSTACLES)) == 23
    assert GM.goal_state == GM.state_of(GOAL) == 5
    assert GM.state_of((10, 6)) == 95
    assert [GM.cell_of(s) for s in GM.start_states] == list(START_CELLS)
    assert GM.arrival_cost.sum() == 23
    for cell in OBSTACLES:
        assert GM.arrival_cost[GM.state_of(cell)] == 1.0
    assert GM.homes(3).tolist() == [95, 94, 96]
    for name in ("move", "arrival_reward", "arrival_cost", "start_states"):
        array = getattr(GM, name)
        assert array.flags.c_contiguous and not array.flags.writeable
    assert GM.move.dtype == np.int64 and GM.start_states.dtype == np.int64
    assert GM.arrival_reward.dtype == np.float64


def test_state_index_round_trip():
    for s in range(GM.n_states):
        row, col = GM.cell_of(s)
        assert s == (row - 1) * 10 + (col - 1) == GM.state_of((row, col))
    with pytest.raises(ValueError):
        GM.state_of((0, 1))
    with pytest.raises(ValueError):
        GM.cell_of(100)


def test_moves_and_walls():
    s = GM.state_of((5, 5))
    assert GM.move[s, UP] == GM.state_of((4, 5))
    assert GM.move[s, DOWN] == GM.state_of((6, 5))
    assert GM.move[s, LEFT] == GM.state_of((5, 4))
    assert GM.move[s, RIGHT] == GM.state_of((5, 6))
    corner = GM.state_of((1, 1))
    assert GM.move[corner, UP] == corner and GM.move[corner, LEFT] == corner
    bottom_right = GM.state_of((10, 10))
    assert GM.move[bottom_right, DOWN] == bottom_right and GM.move[bottom_right, RIGHT] == bottom_right


def test_arrival_reward_formula():
    assert GM.arrival_reward[GM.goal_state] == 1.0
    for cell in [(10, 1), (10, 6), (5, 5), (1, 5), (2, 6)]:
        distance = math.hypot(cell[0] - 1, cell[1] - 6)
        expected = 0.1 * (1 - distance / math.sqrt(106))
        assert GM.arrival_reward[GM.state_of(cell)] == pytest.approx(expected, abs=1e-15)
    assert GM.arrival_reward[GM.state_of((10, 1))] == pytest.approx(0.0, abs=1e-15)


def test_grid_map_validation():
    with pytest.raises(ValueError, match="outside"):
        GridMap(goal=(0, 6))
    with pytest.raises(ValueError, match="obstacle"):
        GridMap(goal=(1, 2))
    gm = GridMap(start_cells=((10, 6), (9, 2), (10, 5)))  # (9, 2) is an obstacle: skipped
    assert [gm.cell_of(s) for s in gm.start_states] == [(10, 6), (10, 5)]
    with pytest.raises(ValueError, match="number of start cells"):
        gm.homes(3)
    with pytest.raises(ValueError, match="number of start cells"):
        GM.homes(11)
    assert GridMap() == GM and hash(GridMap()) == hash(GM)


def test_sample_actual_actions_contract():
    slip = 0.03
    actions = np.full(8, RIGHT, dtype=np.int64)
    uniforms = np.array([0.0, 0.0074, 0.0075, 0.0151, 0.0226, 0.029999, 0.03, 0.9])
    out = np.empty(8, dtype=np.int64)
    sample_actual_actions(actions, uniforms, slip, out)
    assert out.tolist() == [UP, UP, DOWN, LEFT, RIGHT, RIGHT, RIGHT, RIGHT]
    # the replacement is uniform over the four actions
    rng = np.random.default_rng(0)
    uniforms = rng.random(200_000)
    out = np.empty(uniforms.size, dtype=np.int64)
    sample_actual_actions(np.zeros(uniforms.size, dtype=np.int64), uniforms, slip, out)
    frequencies = np.bincount(out, minlength=4) / uniforms.size
    np.testing.assert_allclose(frequencies, [1 - slip + slip / 4, slip / 4, slip / 4, slip / 4], atol=2e-3)


def test_goal_relocates_home():
    below_goal = GM.state_of((2, 6))
    positions, rewards, costs = _apply([below_goal], [UP], [GM.start_states[0]], False)
    assert positions.tolist() == [GM.start_states[0]] and rewards[0] == 1.0 and costs[0] == 0.0
    # home of agent 1 is (10, 5)
    positions, rewards, _ = _apply([GM.start_states[0], below_goal], [DOWN, UP], GM.homes(2), False)
    assert positions.tolist() == [GM.start_states[0], GM.start_states[1]] and rewards[1] == 1.0


def test_goal_relocates_to_first_free_start_cell_under_no_overlap():
    below_goal = GM.state_of((2, 6))
    home0, home1, home2 = GM.homes(3)
    # agent 1 sits on agent 0's home when agent 0 (which moves first) reaches the goal: agent 0
    # goes to the first free start cell, (10, 5) = home1; then agent 1 moves up
    start = [below_goal, home0, GM.state_of((5, 5))]
    positions, rewards, _ = _apply(start, [UP, UP, UP], [home0, home1, home2], True)
    assert positions.tolist() == [home1, GM.state_of((9, 6)), GM.state_of((4, 5))] and rewards[0] == 1.0
    # without no-overlap the agent goes home regardless
    positions, _, _ = _apply([below_goal, home0], [UP, RIGHT], [home0, home1], False)
    assert positions[0] == home0
    # home0 and home1 occupied: the next start cell in order, (10, 7)
    positions, _, _ = _apply([below_goal, home0, home1], [UP, DOWN, DOWN], [home0, home1, home2], True)
    assert positions[0] == GM.state_of((10, 7))


def test_no_overlap_blocks_moves_in_index_order():
    a, b = GM.state_of((7, 5)), GM.state_of((7, 6))
    # agent 0 moves right into agent 1's cell: blocked, it stays and gets its own cell's reward
    positions, rewards, _ = _apply([a, b], [RIGHT, RIGHT], GM.homes(2), True)
    assert positions.tolist() == [a, GM.state_of((7, 7))]
    assert rewards[0] == GM.arrival_reward[a]
    # agent 1 moves first out of the way only if it has the lower index
    positions, _, _ = _apply([b, a], [RIGHT, RIGHT], GM.homes(2), True)
    assert positions.tolist() == [GM.state_of((7, 7)), b]
    # without interaction they may share a cell
    positions, _, _ = _apply([a, b], [RIGHT, LEFT], GM.homes(2), False)
    assert positions.tolist() == [b, a]
    positions, _, _ = _apply([a, b], [RIGHT, DOWN], GM.homes(2), False)
    assert positions[0] == b


def test_obstacle_cost_and_staying_in_place():
    cell = GM.state_of((2, 4))  # (1, 4) above is an obstacle
    positions, rewards, costs = _apply([cell], [UP], [GM.start_states[0]], False)
    assert positions[0] == GM.state_of((1, 4)) and costs[0] == 1.0
    assert rewards[0] == GM.arrival_reward[GM.state_of((1, 4))]
    corner = GM.state_of((10, 1))
    positions, rewards, costs = _apply([corner], [DOWN], [GM.start_states[0]], False)
    assert positions[0] == corner and costs[0] == 0.0 and rewards[0] == GM.arrival_reward[corner]


def test_world_step_is_sample_then_apply():
    rng = np.random.default_rng(1)
    positions = GM.homes(3).copy()
    reference = positions.copy()
    actions = np.array([UP, LEFT, RIGHT], dtype=np.int64)
    for _ in range(500):
        uniforms = rng.random(3)
        rewards, costs = np.empty(3), np.empty(3)
        world = GM.arrays(GM.homes(3), True)
        world.uniforms[:] = uniforms
        world_step(world, positions, actions, rewards, costs)
        actual = world.actual_actions
        expected_actual = np.empty(3, dtype=np.int64)
        sample_actual_actions(actions, uniforms, GM.slip_prob, expected_actual)
        reference, r, c = _apply(reference, expected_actual, GM.homes(3), True)
        assert np.array_equal(actual, expected_actual) and np.array_equal(positions, reference)
        assert np.array_equal(rewards, r) and np.array_equal(costs, c)


def test_single_agent_model_rows_and_expectations():
    model = single_agent_model()
    assert model.P.shape == (100, 4, 100)
    np.testing.assert_allclose(model.P.sum(axis=2), 1.0, atol=1e-12)
    # intended move with probability 1 - slip + slip / 4
    s = GM.state_of((5, 5))
    assert model.P[s, UP, GM.state_of((4, 5))] == pytest.approx(1 - 0.03 + 0.0075)
    assert model.P[s, UP, GM.state_of((6, 5))] == pytest.approx(0.0075)
    # the goal is never arrived at in P: the agent jumps to its home
    assert model.P[:, :, GM.goal_state].max() == 0.0
    below_goal = GM.state_of((2, 6))
    assert model.P[below_goal, UP, GM.start_states[0]] == pytest.approx(1 - 0.03 + 0.0075)
    assert model.initial_distribution[GM.start_states[0]] == 1.0
    assert model.n_constraints == 1


def test_single_agent_model_reward_matches_enumeration():
    model = single_agent_model()
    probs = np.full((4, 4), 0.03 / 4) + np.eye(4) * 0.97
    for s in [0, 15, 16, 95, GM.state_of((2, 6))]:
        for a in range(4):
            expected_r = sum(probs[a, b] * GM.arrival_reward[GM.move[s, b]] for b in range(4))
            expected_c = sum(probs[a, b] * GM.arrival_cost[GM.move[s, b]] for b in range(4))
            assert model.R[s, a] == pytest.approx(expected_r)
            assert model.C[0, s, a] == pytest.approx(expected_c)


def test_agent_model_depends_on_home():
    model = agent_model(GM, 1)
    below_goal = GM.state_of((2, 6))
    assert model.P[below_goal, UP, GM.start_states[1]] == pytest.approx(0.9775)
    assert model.P[below_goal, UP, GM.start_states[0]] == 0.0
    with pytest.raises(ValueError):
        agent_model(GM, 10)


def test_joint_model_with_one_agent_equals_single_agent_model():
    single = single_agent_model()
    joint = joint_model(GM, n_agents=1)
    assert joint.is_sparse and joint.P.shape == (400, 100)
    np.testing.assert_allclose(joint.dense_transitions(), single.P, atol=1e-15)
    np.testing.assert_allclose(joint.R, single.R, atol=1e-15)
    np.testing.assert_allclose(joint.C, single.C, atol=1e-15)
    np.testing.assert_array_equal(joint.initial_distribution, single.initial_distribution)
    joint_no_overlap = joint_model(GM, n_agents=1, no_overlap=True)
    np.testing.assert_allclose(joint_no_overlap.dense_transitions(), single.P, atol=1e-15)


def test_joint_index_round_trip():
    rng = np.random.default_rng(0)
    for n_agents in (1, 2, 3):
        for _ in range(20):
            positions = rng.integers(0, 100, n_agents)
            index = encode_joint_state(positions, 100)
            assert index == sum(int(p) * 100**i for i, p in enumerate(positions))
            np.testing.assert_array_equal(decode_joint_state(index, n_agents, 100), positions)
            actions = rng.integers(0, 4, n_agents)
            a_index = encode_joint_action(actions)
            assert a_index == sum(int(a) * 4**i for i, a in enumerate(actions))
            np.testing.assert_array_equal(decode_joint_action(a_index, n_agents), actions)
    assert encode_joint_state([5, 1], 100) == 105  # agent 0 is the least significant digit
    with pytest.raises(ValueError):
        decode_joint_state(100**2, 2, 100)
    with pytest.raises(ValueError):
        encode_joint_state([100], 100)


def test_joint_model_two_agents_without_interaction_is_a_product():
    joint = joint_model(GM, n_agents=2, no_overlap=False)
    models = [agent_model(GM, 0), agent_model(GM, 1)]
    P = joint.transition_matrix()
    rng = np.random.default_rng(0)
    for _ in range(25):
        s0, s1 = rng.integers(0, 100, 2)
        a0, a1 = rng.integers(0, 4, 2)
        row = encode_joint_state([s0, s1], 100) * 16 + encode_joint_action([a0, a1])
        expected = np.outer(models[1].P[s1, a1], models[0].P[s0, a0]).ravel()
        np.testing.assert_allclose(P[row].toarray().ravel(), expected, atol=1e-15)
        s_joint, a_joint = divmod(row, 16)
        assert joint.R[s_joint, a_joint] == pytest.approx(models[0].R[s0, a0] + models[1].R[s1, a1])
        assert joint.C[0, s_joint, a_joint] == pytest.approx(models[0].C[0, s0, a0] + models[1].C[0, s1, a1])


def test_joint_model_two_agents_no_overlap_builds():
    joint = joint_model(GM, n_agents=2, no_overlap=True)
    assert joint.P.shape == (10_000 * 16, 10_000)
    assert joint.R.shape == (10_000, 16) and joint.C.shape == (1, 10_000, 16)
    np.testing.assert_allclose(np.asarray(joint.P.sum(axis=1)).ravel(), 1.0, atol=1e-12)
    homes = GM.homes(2)
    assert joint.initial_distribution[encode_joint_state(homes, 100)] == 1.0
    # from distinct cells no transition leads to a shared cell
    P = joint.P.tocoo()
    rows_state = P.row // 16
    src0, src1 = rows_state % 100, rows_state // 100
    dst0, dst1 = P.col % 100, P.col // 100
    valid_source = src0 != src1
    assert not np.any((dst0 == dst1)[valid_source])
    # team reward is at most the sum of two goal arrivals
    assert joint.R.max() <= 2.0 and joint.C.max() <= 2.0


def test_joint_model_refuses_beyond_budget():
    with pytest.raises(ValueError, match="max_entries"):
        joint_model(GM, n_agents=3)
    with pytest.raises(ValueError, match="max_entries"):
        joint_model(GM, n_agents=2, max_entries=1000)
    with pytest.raises(ValueError, match="start cells"):
        joint_model(GM, n_agents=11)
