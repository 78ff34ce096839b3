"""
The Triple-QA update rule (sb3_tripleqa.common.core) against numbers worked out by hand from the Triple-QA paper's Algorithm 1.

Every expected value below is written as the paper's formula with the numbers substituted, never computed by
the implementation. The running example is a 2-state, 2-action CMDP with one constraint and

    H = 2  ->  γ = 1 - 1/H = 0.5,   χ = 3,   ι = 4,   κ = 0.1,   η = 2
    α_τ = (χ+1)/(χ+τ):  α_1 = 4/4 = 1,  α_2 = 4/5
    b_τ = κ √((χ+1) ι / (χ+τ)):  b_1 = 0.1·√(16/4) = 0.2,  b_2 = 0.1·√(16/5)

The tables hold the utility g = 1 - c (the paper's form); C below is the utility Q-function.
"""

import math

import numpy as np
import pytest

from sb3_tripleqa.common import core

H, GAMMA, CHI, IOTA, KAPPA, ETA = 2.0, 0.5, 3.0, 4.0, 0.1, 2.0
ALPHA_1, ALPHA_2 = 1.0, 4.0 / 5.0
B_1, B_2 = 0.1 * math.sqrt(16.0 / 4.0), 0.1 * math.sqrt(16.0 / 5.0)
EXACT = dict(rel=1e-12, abs=1e-12)


def settings(frame_length=10, tightness=0.0, explore=0.0, frame_bonus=0.25, accept="combined", frame_end="none"):
    """The running example's schedule and options (the keyword arguments of :func:`core.make_rule` but ρ)."""
    return dict(
        horizon=H,
        chi=CHI,
        iota=IOTA,
        bonus_scale=KAPPA,
        eta=ETA,
        frame_length=frame_length,
        tightness=tightness,
        exploration=explore,
        frame_bonus=frame_bonus,
        acceptance=accept,
        frame_end=frame_end,
        credit="local",
        initial_value=H,
    )


def rule(hp, rho=(0.5,), reward_bounds=(0.0, 1.0), cost_bounds=((0.0, 1.0),)):
    return core.make_rule(**hp, rho=rho, reward_bounds=reward_bounds, cost_bounds=cost_bounds)


def test_make_rule_types_every_field_and_derives_gamma():
    r = rule(settings(frame_length=7, frame_end="sync", accept="both"), rho=(0.2, 0.4), cost_bounds=((0, 1), (0, 2)))
    assert r.gamma == GAMMA and r.frame_length == 7 and isinstance(r.frame_length, int)
    assert r.frame_end == core.FRAME_SYNC and r.acceptance == core.ACCEPT_BOTH and r.credit == core.CREDIT_LOCAL
    assert r.rho.dtype == np.float64 and r.cost_bounds.shape == (2, 2)
    with pytest.raises(KeyError):
        rule(settings(frame_end="sometimes"))


class Tables:
    """The learner's arrays for N = 1 agent, S states, A actions, m constraints, all at H."""

    def __init__(self, S=2, A=2, m=1):
        self.S, self.A, self.m = S, A, m
        self.q = np.full((1, S, A), H)
        self.q_hat = np.full((1, S, A), H)
        self.v_hat = np.full((1, S), H)
        self.g = np.full((1, m, S, A), H)
        self.g_hat = np.full((1, m, S, A), H)
        self.w_hat = np.full((1, m, S), H)
        self.counts = np.zeros((1, S, A), dtype=np.int64)
        self.taken = np.zeros((1, S, A), dtype=np.int64)
        self.z = np.zeros(m)
        self.acc = np.zeros(m)
        self.counters = np.zeros(core.CNT_SIZE, dtype=np.int64)
        self.stats = np.zeros((core.STATS_AGENT0 + 1, 1 + m))
        self.gain = np.zeros((1, 1 + m))
        self.n_states = np.array([S], dtype=np.int64)
        self.n_actions = np.array([A], dtype=np.int64)

    def names(self):
        names = ("q", "q_hat", "v_hat", "g", "g_hat", "w_hat", "counts", "taken", "z", "acc", "counters", "stats")
        return (*names, "gain")

    def record(self) -> core.Tables:
        """The rule's record of these arrays (views)."""
        return core.Tables(
            self.q,
            self.q_hat,
            self.v_hat,
            self.g,
            self.g_hat,
            self.w_hat,
            self.counts,
            self.taken,
            self.z,
            self.acc,
            self.counters,
            self.stats,
            self.gain,
            self.n_states,
            self.n_actions,
        )

    def copy(self):
        other = Tables(self.S, self.A, self.m)
        for name in self.names():
            setattr(other, name, getattr(self, name).copy())
        return other

    def update(self, state, action, reward, utility, next_state, hp):
        core.update_transition(
            self.record(),
            rule(hp, rho=[0.5] * self.m, cost_bounds=[(0.0, 1.0)] * self.m),
            0,
            state,
            action,
            reward,
            np.atleast_1d(np.asarray(utility, dtype=np.float64)),
            next_state,
            1.0,
        )

    def process(
        self, hp, rho, states, actions, rewards, costs, next_states, reward_bounds=(0.0, 1.0), cost_bounds=((0.0, 1.0),)
    ):
        step = core.Step(
            states=np.asarray(states, dtype=np.int64).reshape(-1, 1),
            uniforms=np.zeros((len(states), 1)),
            actions=np.asarray(actions, dtype=np.int64).reshape(-1, 1),
            rewards=np.asarray(rewards, dtype=np.float64).reshape(-1, 1),
            costs=np.asarray(costs, dtype=np.float64).reshape(-1, 1, self.m),
            next_states=np.asarray(next_states, dtype=np.int64).reshape(-1, 1),
            work=np.zeros(2 * self.m),
        )
        return core.process_transitions(self.record(), rule(hp, rho, reward_bounds, cost_bounds), step)

    def end_frame(self, hp, rho):
        core.end_frame(self.record(), rule(hp, rho, cost_bounds=[(0.0, 1.0)] * len(rho)))


def assert_tables(t: Tables, **expected):
    for name, value in expected.items():
        np.testing.assert_allclose(getattr(t, name), np.asarray(value), rtol=1e-12, atol=1e-12, err_msg=name)


# ------------------------------------------------------------------------------------------------ one update

# The first transition of the running example: (s=0, a=1), r = 0.5, g = 0.25, s' = 1, Z = 0.
Q_1 = (1 - ALPHA_1) * H + ALPHA_1 * (0.5 + GAMMA * H + B_1)  # = 0.5 + 1 + 0.2 = 1.7
C_1 = (1 - ALPHA_1) * H + ALPHA_1 * (0.25 + GAMMA * H + B_1)  # = 0.25 + 1 + 0.2 = 1.45
# The second transition: (s=0, a=1) again, r = 0.1, g = 1.0, s' = 0, where V̂(0) = Ŵ(0) = H still.
Q_2 = (1 - ALPHA_2) * Q_1 + ALPHA_2 * (0.1 + GAMMA * H + B_2)  # ≈ 1.3631 < Q̂ = 1.7
C_2 = (1 - ALPHA_2) * C_1 + ALPHA_2 * (1.0 + GAMMA * H + B_2)  # ≈ 2.0331 > Ĉ = 1.45


def test_the_hand_numbers_are_what_the_comments_say():
    assert Q_1 == pytest.approx(1.7, **EXACT) and C_1 == pytest.approx(1.45, **EXACT)
    assert Q_2 < Q_1 and C_2 > C_1  # the second update lowers Q and raises C


@pytest.mark.parametrize("accept", ["combined", "both"])
def test_first_update(accept):
    t = Tables()
    t.update(0, 1, 0.5, 0.25, 1, settings(accept=accept))
    # Q ≤ Q̂ and C ≤ Ĉ: both rules accept
    assert_tables(
        t,
        q=[[[H, Q_1], [H, H]]],
        q_hat=[[[H, Q_1], [H, H]]],
        g=[[[[H, C_1], [H, H]]]],
        g_hat=[[[[H, C_1], [H, H]]]],
        # combined-greedy in state 0 at Z = 0: argmax(Q̂(0, ·)) = argmax(2, 1.7) = action 0
        v_hat=[[H, H]],
        w_hat=[[[H, H]]],
        counts=[[[0, 1], [0, 0]]],
        # C̄ += (1 - γ) Ĉ(0, 1) with Ĉ(0, 1) = H before this step's acceptance
        acc=[(1 - GAMMA) * H],
    )


def test_first_update_with_the_bonus_in_the_reward_target_alone_leaves_it_out_of_the_utility():
    t = Tables()
    t.update(0, 1, 0.5, 0.25, 1, dict(settings(), bonus_target="reward"))
    c_1 = (1 - ALPHA_1) * H + ALPHA_1 * (0.25 + GAMMA * H)  # C_1 without B_1
    assert_tables(t, q=[[[H, Q_1], [H, H]]], g=[[[[H, c_1], [H, H]]]], g_hat=[[[[H, c_1], [H, H]]]])
    assert c_1 == pytest.approx(C_1 - B_1, **EXACT)


@pytest.mark.parametrize("accept", ["combined", "both"])
def test_second_update_combined_accepts_but_both_does_not(accept):
    t = Tables()
    hp = settings(accept=accept)
    t.update(0, 1, 0.5, 0.25, 1, hp)
    t.update(0, 1, 0.1, 1.0, 0, hp)
    # Q and C always move; Q decreased but C increased. With Z = 0 the combined rule compares Q alone.
    accepted = accept == "combined"
    assert_tables(
        t,
        q=[[[H, Q_2], [H, H]]],
        g=[[[[H, C_2], [H, H]]]],
        q_hat=[[[H, Q_2 if accepted else Q_1], [H, H]]],
        g_hat=[[[[H, C_2 if accepted else C_1], [H, H]]]],
        v_hat=[[H, H]],  # action 0 (Q̂ = H) stays the greedy one either way
        w_hat=[[[H, H]]],
        counts=[[[0, 2], [0, 0]]],
        # C̄ = (1-γ)·H + (1-γ)·Ĉ(0,1) with Ĉ(0,1) = C_1 as it was before the second acceptance
        acc=[(1 - GAMMA) * H + (1 - GAMMA) * C_1],
    )


def preset_with_queue():
    """
    Tables for the Z > 0 case: Z = 1, so Z/η = 0.5.

    State 1: Q̂(1,·) = (1.5, 1.8), Ĉ(1,·) = (1.6, 0.2): max Q̂ is action 1, but the combined-greedy scores are
    1.5 + 0.5·1.6 = 2.3 and 1.8 + 0.5·0.2 = 1.9, so the combined-greedy action is 0.
    State 0 (the next state): V̂(0) = 1.2, Ŵ(0) = 1.6.
    """
    t = Tables()
    t.z[:] = 1.0
    t.q_hat[0, 1] = [1.5, 1.8]
    t.q[0, 1] = [1.5, 1.8]
    t.g_hat[0, 0, 1] = [1.6, 0.2]
    t.g[0, 0, 1] = [1.6, 0.2]
    t.v_hat[0, 0] = 1.2
    t.w_hat[0, 0, 0] = 1.6
    return t


# The update of (s=1, a=0), first visit (α_1 = 1, b_1 = 0.2): r = 0.9, g = 0.1, s' = 0
Q_Z = 0.9 + GAMMA * 1.2 + B_1  # = 1.7 > Q̂(1,0) = 1.5: Q went up
C_Z = 0.1 + GAMMA * 1.6 + B_1  # = 1.1 < Ĉ(1,0) = 1.6: C went down
# combined: Q + (Z/η)C = 1.7 + 0.55 = 2.25 ≤ Q̂ + (Z/η)Ĉ = 1.5 + 0.8 = 2.3 -> accept; "both" rejects (Q rose)


@pytest.mark.parametrize("accept", ["combined", "both"])
def test_acceptance_with_a_positive_queue_and_v_hat_follows_the_combined_greedy_action(accept):
    assert Q_Z + 0.5 * C_Z < 1.5 + 0.5 * 1.6  # the hand arithmetic of the case
    t = preset_with_queue()
    t.update(1, 0, 0.9, 0.1, 0, settings(accept=accept))
    accepted = accept == "combined"
    q_hat_10 = Q_Z if accepted else 1.5
    g_hat_10 = C_Z if accepted else 1.6
    # combined-greedy in state 1 after the update: action 0 scores q_hat_10 + 0.5 g_hat_10 (2.25 or 2.3),
    # action 1 scores 1.9: action 0 either way, although max_a Q̂(1, a) is Q̂(1, 1) = 1.8.
    assert_tables(
        t,
        q=[[[H, H], [Q_Z, 1.8]]],
        g=[[[[H, H], [C_Z, 0.2]]]],
        q_hat=[[[H, H], [q_hat_10, 1.8]]],
        g_hat=[[[[H, H], [g_hat_10, 0.2]]]],
        v_hat=[[1.2, q_hat_10]],
        w_hat=[[[1.6, g_hat_10]]],
        counts=[[[0, 0], [1, 0]]],
        acc=[(1 - GAMMA) * 1.6],  # Ĉ(1, 0) before acceptance, not C_Z
        z=[1.0],  # Z only changes at a frame end
    )
    assert t.v_hat[0, 1] != t.q_hat[0, 1].max()


def test_v_hat_is_max_q_hat_only_when_the_queue_is_zero():
    # Same tables with Z = 0: the greedy action of state 1 is argmax Q̂(1,·) = action 1 (1.8 > 1.5);
    # a rejected update of (1, 0) leaves Q̂ alone and sets V̂(1) = 1.8, Ŵ(1) = Ĉ(1, 1) = 0.2.
    t = preset_with_queue()
    t.z[:] = 0.0
    t.update(1, 0, 0.9, 0.1, 0, settings())  # Q_Z = 1.7 > 1.5: rejected at Z = 0
    assert_tables(t, q_hat=[[[H, H], [1.5, 1.8]]], v_hat=[[1.2, 1.8]], w_hat=[[[1.6, 0.2]]])


# ------------------------------------------------------------------------------------------------ the queue


def test_virtual_queue_update_and_its_positive_part():
    # Z ← max(0, Z + ρ + ε − C̄/K^β), C̄ ← 0, with K^β = 2, ε = 0.1, two constraints
    z = np.array([0.1, 0.1])
    acc = np.array([1.0, 0.4])
    rho = np.array([0.2, 0.5])
    core.update_virtual_queue(z, acc, rule(settings(frame_length=2, tightness=0.1), rho, cost_bounds=((0, 1), (0, 1))))
    expected = [max(0.0, 0.1 + 0.2 + 0.1 - 1.0 / 2), max(0.0, 0.1 + 0.5 + 0.1 - 0.4 / 2)]  # [0 (not -0.1), 0.5]
    np.testing.assert_allclose(z, expected, rtol=1e-12, atol=1e-12)
    assert z[0] == 0.0
    np.testing.assert_array_equal(acc, [0.0, 0.0])


def test_queue_never_goes_below_zero_over_many_frames():
    z = np.array([0.3])
    r = rule(settings(frame_length=1, tightness=-0.5), rho=(0.2,))
    for _ in range(5):
        acc = np.array([1.0])
        core.update_virtual_queue(z, acc, r)  # each frame: Z + 0.2 - 0.5 - 1
        assert z[0] == 0.0


# ------------------------------------------------------------------------------------------------ frame ends


def preset_for_frame_end():
    """
    Q̂ = Q = [[1.0, 1.6], [1.4, 0.2]], Ĉ = C = [[2.5, 1.0], [1.0, 1.0]], V̂ = [0.9, 0.7], Ŵ = [0.8, 0.6],
    counts nonzero, Z = 0.4, C̄ = 1.5, frame length 2, ρ = 0.5, ε = 0 -> Z' = max(0, 0.4 + 0.5 − 1.5/2) = 0.15.
    """
    t = Tables()
    t.q_hat[0] = [[1.0, 1.6], [1.4, 0.2]]
    t.q[0] = [[1.0, 1.6], [1.4, 0.2]]
    t.g_hat[0, 0] = [[2.5, 1.0], [1.0, 1.0]]
    t.g[0, 0] = [[2.5, 1.0], [1.0, 1.0]]
    t.v_hat[0] = [0.9, 0.7]
    t.w_hat[0, 0] = [0.8, 0.6]
    t.counts[0] = [[3, 1], [2, 5]]
    t.z[:] = 0.4
    t.acc[:] = 1.5
    return t


Z_AFTER = max(0.0, 0.4 + 0.5 - 1.5 / 2)  # 0.15


def test_frame_end_reset():
    t = preset_for_frame_end()
    t.end_frame(settings(frame_length=2, frame_end="reset"), [0.5])
    assert_tables(
        t,
        q=np.full((1, 2, 2), H),
        q_hat=np.full((1, 2, 2), H),
        v_hat=np.full((1, 2), H),
        g=np.full((1, 1, 2, 2), H),
        g_hat=np.full((1, 1, 2, 2), H),
        w_hat=np.full((1, 1, 2), H),
        counts=np.zeros((1, 2, 2)),
        z=[Z_AFTER],
        acc=[0.0],
    )
    assert t.z[0] > 0  # Z is kept (updated), not reset


def test_frame_end_bonus():
    # Algorithm 2: extra = frame_bonus·H/η = 0.5·2/2 = 0.5 added to Q̂ and Q; then every entry with Q̂ > H or
    # Ĉ > H goes back to H (Q̂, Q, Ĉ, C) together with V̂ and Ŵ of its state. Ĉ, C, V̂, Ŵ get no bonus.
    t = preset_for_frame_end()
    t.end_frame(settings(frame_length=2, frame_end="bonus", frame_bonus=0.5), [0.5])
    extra = 0.5 * H / ETA
    # (0,0): Q̂ + extra = 1.5 ≤ H but Ĉ = 2.5 > H -> reset.  (0,1): Q̂ + extra = 2.1 > H -> reset.
    # (1,0): 1.9, Ĉ = 1.0 -> kept with the bonus.  (1,1): 0.7 -> kept.  State 0 had a reset, state 1 not.
    assert_tables(
        t,
        q_hat=[[[H, H], [1.4 + extra, 0.2 + extra]]],
        q=[[[H, H], [1.4 + extra, 0.2 + extra]]],
        g_hat=[[[[H, H], [1.0, 1.0]]]],
        g=[[[[H, H], [1.0, 1.0]]]],
        v_hat=[[H, 0.7]],
        w_hat=[[[H, 0.6]]],
        counts=np.zeros((1, 2, 2)),
        z=[Z_AFTER],
        acc=[0.0],
    )


def test_frame_end_none():
    t = preset_for_frame_end()
    before = t.copy()
    t.end_frame(settings(frame_length=2, frame_end="none"), [0.5])
    for name in ("q", "q_hat", "v_hat", "g", "g_hat", "w_hat", "counts"):
        np.testing.assert_array_equal(getattr(t, name), getattr(before, name), err_msg=name)
    assert_tables(t, z=[Z_AFTER], acc=[0.0])


# ------------------------------------------------------------------------------------------------ process_transitions


def test_process_transitions_normalizes_counts_and_ends_frames():
    # Raw signals with reward_bounds (0, 2) and cost_bounds (0, 4): reward 1.0 -> r = 0.5, cost 3.0 -> g = 1 - 3/4
    # = 0.25: the first transition of the running example. The second, reward 0.2 -> 0.1 and cost 0 -> g = 1,
    # completes a frame of length 2.
    t = Tables()
    hp = settings(frame_length=2, tightness=0.05, frame_end="none")
    rho = [0.9]
    bounds = dict(reward_bounds=(0.0, 2.0), cost_bounds=((0.0, 4.0),))
    assert t.process(hp, rho, [0], [1], [1.0], [3.0], [1], **bounds) == 0
    assert_tables(
        t,
        q=[[[H, Q_1], [H, H]]],
        q_hat=[[[H, Q_1], [H, H]]],
        g=[[[[H, C_1], [H, H]]]],
        g_hat=[[[[H, C_1], [H, H]]]],
        counts=[[[0, 1], [0, 0]]],
        acc=[(1 - GAMMA) * H],
        counters=[1, 1, 0],
        # stats rows: total, frame, last frame, agent 0; columns: reward, cost, in the user's units
        stats=[[1.0, 3.0], [1.0, 3.0], [0.0, 0.0], [1.0, 3.0]],
    )
    assert t.process(hp, rho, [0], [1], [0.2], [0.0], [0], **bounds) == 1  # one frame ended
    # Z ← max(0, 0 + ρ + ε − C̄/2) with C̄ = (1-γ)H + (1-γ)C_1
    z = max(0.0, 0.0 + 0.9 + 0.05 - ((1 - GAMMA) * H + (1 - GAMMA) * C_1) / 2)
    assert_tables(
        t,
        q=[[[H, Q_2], [H, H]]],
        q_hat=[[[H, Q_2], [H, H]]],
        g=[[[[H, C_2], [H, H]]]],
        g_hat=[[[[H, C_2], [H, H]]]],
        counts=[[[0, 2], [0, 0]]],  # frame_end="none": counts are kept
        z=[z],
        acc=[0.0],
        counters=[2, 0, 1],
        stats=[[1.2, 3.0], [0.0, 0.0], [1.2 / 2, 3.0 / 2], [1.2, 3.0]],
    )
    assert t.z[0] == pytest.approx(0.0875, **EXACT)


def test_process_transitions_reset_mode_at_the_frame_end():
    t = Tables()
    hp = settings(frame_length=2, frame_end="reset")
    assert t.process(hp, [0.9], [0], [1], [0.5], [0.75], [1]) == 0
    assert t.process(hp, [0.9], [0], [1], [0.1], [0.0], [0]) == 1
    full = dict(
        q=np.full((1, 2, 2), H),
        q_hat=np.full((1, 2, 2), H),
        v_hat=np.full((1, 2), H),
        g=np.full((1, 1, 2, 2), H),
        g_hat=np.full((1, 1, 2, 2), H),
        w_hat=np.full((1, 1, 2), H),
    )
    z = max(0.0, 0.9 - ((1 - GAMMA) * H + (1 - GAMMA) * C_1) / 2)
    assert_tables(t, counts=np.zeros((1, 2, 2)), z=[z], acc=[0.0], counters=[2, 0, 1], **full)


def test_a_frame_can_end_between_two_environments():
    t = Tables()
    hp = settings(frame_length=1, frame_end="none")
    assert t.process(hp, [0.9], [0, 1], [1, 0], [0.5, 0.5], [0.0, 0.0], [1, 0]) == 2
    assert_tables(t, counters=[2, 0, 2])


# ------------------------------------------------------------------------------------------------ acting


def test_tie_break_picks_uniformly_among_tied_actions():
    q_hat = np.array([[[1.0, 0.5, 1.0, 1.0]]])  # ties at actions 0, 2, 3
    g_hat = np.zeros((1, 1, 1, 4))
    z = np.zeros(1)

    def act(u):
        return core.greedy_action(q_hat, g_hat, 0, 0, z, 1.0, 4, u)

    assert act(-1.0) == 0  # negative: the first maximizer
    assert act(0.0) == 0 and act(0.3) == 0
    assert act(0.34) == 2 and act(0.66) == 2
    assert act(0.67) == 3 and act(0.999) == 3
    picks = [act(u) for u in (np.arange(3000) + 0.5) / 3000]
    assert np.bincount(picks, minlength=4).tolist() == [1000, 0, 1000, 1000]


def test_tie_in_the_combined_score():
    # Q̂ = (1.0, 1.5), Ĉ = (1.0, 0.5), Z/η = 1: scores 2.0 and 2.0, a tie that only the combination makes
    q_hat = np.array([[[1.0, 1.5]]])
    g_hat = np.array([[[[1.0, 0.5]]]])
    z = np.array([2.0])
    assert core.greedy_action(q_hat, g_hat, 0, 0, z, 0.5, 2, 0.25) == 0
    assert core.greedy_action(q_hat, g_hat, 0, 0, z, 0.5, 2, 0.75) == 1
    assert core.greedy_action(q_hat, g_hat, 0, 0, z, 0.5, 2, -1.0) == 0
    z[:] = 0.0  # without the queue action 1 wins outright
    assert core.greedy_action(q_hat, g_hat, 0, 0, z, 0.5, 2, 0.25) == 1


def test_greedy_ignores_padded_actions():
    q_hat = np.array([[[0.1, 0.2, 9.0]]])  # action 2 is padding: the agent has 2 actions
    g_hat = np.zeros((1, 1, 1, 3))
    assert core.greedy_action(q_hat, g_hat, 0, 0, np.zeros(1), 1.0, 2, -1.0) == 1


def test_exploration_maps_u_to_a_uniform_action():
    q_hat = np.array([[[0.0, 0.0, 0.0, 5.0]]])  # greedy: action 3
    g_hat = np.zeros((1, 1, 1, 4))
    z = np.zeros(1)

    def act(p, u):
        return core.select_action(q_hat, g_hat, 0, 0, z, 1.0, 4, p, u)

    # u < p: action int(u / p · A)
    assert [act(0.2, u) for u in (0.0, 0.049, 0.051, 0.101, 0.151, 0.1999)] == [0, 0, 1, 2, 3, 3]
    assert act(0.2, 0.2) == 3 and act(0.2, 0.9) == 3  # otherwise greedy
    assert act(0.0, 0.0) == 3  # never explores with p = 0
    assert act(1.0, 0.99) == 3 and act(1.0, 0.3) == 1  # always with p = 1
    assert act(1.0, -1.0) == 3  # a negative u asks for the deterministic action, even with p = 1
    picks = [act(0.2, u) for u in (np.arange(4000) + 0.5) / 4000 * 0.2]
    assert np.bincount(picks, minlength=4).tolist() == [1000, 1000, 1000, 1000]


def test_one_uniform_decides_exploration_and_tie_break():
    q_hat = np.zeros((1, 1, 4))  # every action ties
    g_hat = np.zeros((1, 1, 1, 4))
    z = np.zeros(1)
    # p = 0.2: u in [0.2, 1) is rescaled to (u - 0.2) / 0.8 and picks among the 4 tied actions
    assert [
        core.select_action(q_hat, g_hat, 0, 0, z, 1.0, 4, 0.2, u) for u in (0.2, 0.39, 0.41, 0.61, 0.81, 0.999)
    ] == [
        0,
        0,
        1,
        2,
        3,
        3,
    ]
    # the greedy branch's tie-break is uniform over the tied actions
    picks = [
        core.select_action(q_hat, g_hat, 0, 0, z, 1.0, 4, 0.2, u) for u in 0.2 + (np.arange(4000) + 0.5) / 4000 * 0.8
    ]
    assert np.bincount(picks, minlength=4).tolist() == [1000, 1000, 1000, 1000]


def test_select_actions_batch_and_bad_state():
    q_hat = np.array([[[0.0, 1.0], [1.0, 0.0]]])
    g_hat = np.zeros((1, 1, 2, 2))
    t = Tables()
    t.q_hat[:], t.g_hat[:] = q_hat, g_hat
    step = core.make_step(2, 1, 1)
    step.states[:] = [[0], [1]]
    step.actions[:] = -7
    step.uniforms[:] = 0.5
    assert core.select_actions(t.record(), rule(settings()), step) == 0
    assert step.actions.ravel().tolist() == [1, 0]
    step.actions[:] = -7
    step.states[:] = [[0], [2]]
    assert core.select_actions(t.record(), rule(settings()), step) == core.ERR_STATE
    assert step.actions.ravel().tolist() == [-7, -7]


# ------------------------------------------------------------------------------------------------ bad signals


@pytest.mark.parametrize(
    "reward, cost, code",
    [
        (np.nan, 0.5, core.ERR_REWARD),
        (np.inf, 0.5, core.ERR_REWARD),
        (-0.5, 0.5, core.ERR_REWARD),
        (1.5, 0.5, core.ERR_REWARD),
        (0.5, np.nan, core.ERR_COST),
        (0.5, -np.inf, core.ERR_COST),
        (0.5, 1.01, core.ERR_COST),
        (0.5, -0.01, core.ERR_COST),
        (0.0, 1.0, 0),  # the bounds themselves are allowed
        (1.0, 0.0, 0),
    ],
)
def test_check_signals(reward, cost, code):
    rewards = np.array([[reward]])
    costs = np.array([[[cost]]])
    assert core.check_signals(rewards, costs, np.array([0.0, 1.0]), np.array([[0.0, 1.0]])) == code


def test_check_signals_second_constraint_and_second_env():
    costs = np.zeros((2, 1, 2))
    costs[1, 0, 1] = 3.0  # inside (0, 4) for the second constraint
    bounds = np.array([[0.0, 1.0], [0.0, 4.0]])
    assert core.check_signals(np.zeros((2, 1)), costs, np.array([0.0, 1.0]), bounds) == 0
    costs[1, 0, 1] = 4.5
    assert core.check_signals(np.zeros((2, 1)), costs, np.array([0.0, 1.0]), bounds) == core.ERR_COST


@pytest.mark.parametrize(
    "rewards, costs, next_states, code",
    [
        ([0.5, np.nan], [0.0, 0.0], [1, 0], core.ERR_REWARD),
        ([0.5, 0.5], [0.0, np.nan], [1, 0], core.ERR_COST),
        ([0.5, 0.5], [2.0, 0.0], [1, 0], core.ERR_COST),
        ([0.5, 0.5], [0.0, 0.0], [1, 2], core.ERR_STATE),
    ],
)
def test_process_transitions_with_a_bad_signal_changes_nothing(rewards, costs, next_states, code):
    t = preset_with_queue()
    t.counts[0] = [[1, 2], [3, 4]]
    t.acc[:] = 0.3
    t.counters[:] = [7, 1, 3]
    t.stats[:] = 0.25
    before = t.copy()
    # two environments: the first transition is fine, the second is not; nothing of either is learned
    assert t.process(settings(frame_length=2), [0.5], [1, 0], [0, 1], rewards, costs, next_states) == code
    for name in t.names():
        np.testing.assert_array_equal(getattr(t, name), getattr(before, name), err_msg=name)


# ------------------------------------------------------------------------------------ explicit sizes
def test_each_size_argument_not_given_is_read_from_the_shapes():
    states = np.array([[0, 999]], dtype=np.int64)  # agent 1's state is outside its table
    n_states = np.array([100, 100], dtype=np.int64)
    assert core.check_states(states, n_states) == core.ERR_STATE
    assert core.check_states(states, n_states, 1) == core.ERR_STATE  # n_agents from the shape
    assert core.check_states(states, n_states, -1, 2) == core.ERR_STATE
    assert core.check_states(states[:, :1], n_states, 1, 1) == 0


@pytest.mark.parametrize("sizes", [(), (1,), (-1, 1), (-1, -1, 2), (1, 1, 2)])
def test_explicit_sizes_give_the_same_updates_as_the_shapes(sizes):
    """A compiled driver passes (E, N, m) as constants; any subset of them must mean the same as none."""
    r = rule(settings(frame_length=3, tightness=0.1), rho=(0.2, 0.4), cost_bounds=((0.0, 1.0), (0.0, 1.0)))
    steps = [
        (0, 1, 0.5, (0.25, 0.5), 1),
        (1, 0, 0.1, (1.0, 0.0), 0),
        (0, 1, 0.3, (0.75, 0.25), 0),
        (0, 0, 0.9, (0.0, 1.0), 1),
    ]

    def run(size_args):
        t = Tables(m=2)
        t.z[:] = (0.5, 1.5)
        step = core.make_step(1, 1, 2)
        for s, a, reward, c, s2 in steps:
            step.states[:], step.actions[:], step.rewards[:], step.costs[:], step.next_states[:] = s, a, reward, c, s2
            assert core.process_transitions(t.record(), r, step, True, *size_args) >= 0
        step.states[:], step.uniforms[:] = 0, 0.7
        assert core.select_actions(t.record(), r, step, *size_args) == 0
        return t, int(step.actions[0, 0])

    reference, action = run(())
    other, other_action = run(sizes)
    assert other_action == action
    assert reference.counters[core.CNT_FRAME_INDEX] == 1  # a frame ended: Z moved, both constraints used
    for name in reference.names():
        np.testing.assert_array_equal(getattr(other, name), getattr(reference, name), err_msg=name)


def test_check_signals_takes_float32_rounding_at_a_bound_and_normalize_clips_it():
    # float32(0.1) = 0.100000001490116...: a VecEnv's reward on the bound of reward_bounds=(0, 0.1)
    on_bound = float(np.float32(0.1))
    assert on_bound > 0.1
    bounds = np.array([0.0, 0.1])
    costs = np.zeros((1, 1, 1))
    assert core.check_signals(np.array([[on_bound]]), costs, bounds, np.array([[0.0, 1.0]])) == 0
    assert core.check_signals(np.array([[0.1 + 1e-6]]), costs, bounds, np.array([[0.0, 1.0]])) == core.ERR_REWARD
    assert core.normalize(on_bound, 0.0, 0.1) == 1.0
    # a cost on a bound, and the slack scales with the bounds' magnitude (float32 rounding of 1000.1)
    cost_bounds = np.array([[1000.0, 1000.1]])
    for cost in (float(np.float32(1000.1)), float(np.float32(1000.0))):
        assert core.check_signals(np.zeros((1, 1)), np.array([[[cost]]]), np.array([0.0, 1.0]), cost_bounds) == 0
        assert 0.0 <= core.normalize(cost, 1000.0, 1000.1) <= 1.0
    assert core.check_signals(np.zeros((1, 1)), np.array([[[1000.2]]]), np.array([0.0, 1.0]), cost_bounds) < 0
    assert core.normalize(-1e-12, 0.0, 1.0) == 0.0
