"""Explore budgets that retire once their runs stop finding anything (agent.planner.explore_patience)."""
import os
import sys

import numpy as np
import pytest

from daqn.planner import EXPLORE, RMaxPlanner

sys.path.insert(0, os.path.dirname(__file__))
from test_planner_chain import run_episodes  # noqa: E402

A, B, C = (0, 0), (1, 0), (2, 0)  # one-attribute rooms (the location) and a constant


def rooms(patience, n_explore=10):
    return RMaxPlanner(2, 0, m=2, n_explore=n_explore, gamma=0.9, seed=0, joint_attributes=[[0]],
                       explore_scope="local", explore_patience=patience)


def explore(planner, start, end):
    planner.record(planner.choice_for(start, (), EXPLORE), 0.0, end, (), False)


def active(planner, state) -> bool:
    return bool(planner.vi.explore_active(planner.model)[planner.model.state_index[state]])


def test_a_budget_retires_after_runs_in_a_row_that_find_nothing_new():
    patient, paper = rooms(3), rooms(None)
    for planner in (patient, paper):
        explore(planner, A, B)  # a new state: news
        for _ in range(3):
            explore(planner, A, B)  # the same move again
    assert not active(patient, A)
    assert active(paper, A)  # 4 of its 10 runs
    assert int(patient.model.explore_count[patient.model.state_index[A]]) == 4


def test_news_restart_the_count():
    planner = rooms(3)
    explore(planner, A, B)
    explore(planner, A, B)
    explore(planner, A, B)
    explore(planner, A, C)  # a move no explore run had found: the count starts again
    explore(planner, A, B)
    explore(planner, A, B)
    assert active(planner, A)
    explore(planner, A, B)
    assert not active(planner, A)
    explore(planner, B, A)  # another location's first run is news there; A's count is its own
    assert active(planner, B) and not active(planner, A)


def test_the_budget_still_caps_the_runs_and_a_new_round_restarts_the_counts():
    planner = rooms(50, n_explore=3)
    for end in (B, C, B):
        explore(planner, A, end)
    assert not active(planner, A)  # N_explore runs, whatever they found
    planner = rooms(2)
    for _ in range(3):
        explore(planner, A, B)
    assert not active(planner, A)
    planner._new_explore_round()
    assert active(planner, A)


def test_patience_survives_a_checkpoint():
    planner = rooms(3)
    explore(planner, A, B)
    explore(planner, A, B)
    clone = RMaxPlanner(**planner.state_dict()["config"])
    clone.load_state_dict(planner.state_dict())
    assert clone.vi.explore_patience == 3 and clone.model.explore_moves == planner.model.explore_moves
    for p in (planner, clone):
        explore(p, A, B)
        assert active(p, A)
        explore(p, A, B)
        assert not active(p, A)


def test_chain_solved_with_fewer_explore_runs():
    """The key-and-door chain of test_planner_chain: solved either way, with fewer explore runs."""
    runs = {}
    for patience in (None, 3):
        planner = RMaxPlanner(4, 2, m=3, n_explore=12, gamma=0.95, seed=0, joint_attributes=[[0]],
                              explore_scope="local", explore_patience=patience)
        reached, _ = run_episodes(planner, 800, np.random.default_rng(0))
        assert reached
        runs[patience] = int(planner.model.explore_count.view().sum())
    assert runs[3] < runs[None]


def test_bad_patience_is_refused_and_hydra_sets_it():
    from hydra.errors import InstantiationException

    from cli import build_agent

    with pytest.raises(ValueError, match="explore_patience"):
        rooms(0)
    with pytest.raises(InstantiationException, match="explore_patience"):
        build_agent("env=toy_mr", "agent.l0=oracle", "agent.planner.explore_patience=0")
    _, env, eval_env, agent = build_agent("env=toy_mr", "agent.l0=oracle", "agent.planner.explore_patience=20")
    assert agent.planner.vi.explore_patience == 20 and agent.planner.config["explore_patience"] == 20
    for e in (env, eval_env):
        e.close()
