"""Limits near the least achievable cost: the advice the documentation gives there is what the learner does."""

from __future__ import annotations

import warnings

import pytest

from sb3_tripleqa import TripleQA
from sb3_tripleqa.cmdp import TabularCMDP
from sb3_tripleqa.common.tabular import ConstraintViolationWarning
from sb3_tripleqa.lab.suite import case_by_name
from sb3_tripleqa.oracle import solve_cmdp
from sb3_tripleqa.tripleqa.hyperparameters import HYPERPARAMETERS

STEPS = 5_000_000


def _excess_near_least_cost(**settings) -> float:
    """The running cost minus the limit on garnet-ergodic-a with the limit 0.005 above its least cost, seed 0."""
    case = case_by_name("garnet-ergodic-a")
    model = case.model()
    least = -solve_cmdp(TabularCMDP(model.P, -model.C[0], model.C, model.initial_distribution), None).reward
    limit = least + 0.005
    learner = TripleQA("TabularPolicy", case.make_env(), cost_limit=limit, seed=0, **settings)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConstraintViolationWarning)
        learner.learn(STEPS)
    return float(learner.constraint_figures()["avg_cost"][0] - limit)


def test_the_exploration_text_does_not_advise_lowering_it_near_the_least_cost():
    text = {d.name: d.doc for d in HYPERPARAMETERS}["exploration"]
    assert "lower it there" not in text
    assert "do not lower it" in text and "eta=1" in text
    warning = " ".join((ConstraintViolationWarning.__doc__ or "").split())
    assert "a smaller ``exploration`` does not" in warning and "eta=1" in warning


@pytest.mark.slow
def test_near_the_least_cost_a_smaller_exploration_ends_further_over_and_a_smaller_eta_within_the_tolerance():
    default = _excess_near_least_cost()
    assert _excess_near_least_cost(exploration=0.002) > default + 0.002  # stale estimates: further over
    smaller_eta = _excess_near_least_cost(eta=1.0)
    assert smaller_eta <= 0.005 and smaller_eta < default  # Z/η reaches the multiplier sooner
