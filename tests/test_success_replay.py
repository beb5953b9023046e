"""SuccessReplay: a share of each batch from runs that reached an option's goal, weighted by the options' need.

A real DAQN loop on Toy MR (its sectors give options within a few hundred frames) fills the
replay; every replaced row is checked against the rule: its run started in the option's start
state and ended in that option's goal, its reward is 1 exactly at the run's last step and its
Monte-Carlo return is gamma ** steps_left.
"""
from __future__ import annotations

import copy
import sys
from collections import Counter
from pathlib import Path

import pytest
import torch

from daqn.agents.relabel import tag_l1_states
from daqn.agents.success_replay import SuccessReplay

sys.path.insert(0, str(Path(__file__).resolve().parent))
from cli import build_agent  # noqa: E402


def run_loop(*overrides, batches=15):
    torch.manual_seed(0)
    _, env, _, agent = build_agent("env=toy_mr", "agent.learner.learning_starts=300", *overrides)
    collector = agent.make_collector(env, 100, 100 * batches)
    for batch in collector:
        agent.observe(batch)
    return agent


def check_rows(agent, out, replaced):
    model, gamma = agent.planner.model, agent.replay.gamma
    for i in range(replaced):
        head = int(out["head"][i])
        s, e = int(out["l1_state"][i]), int(out["run_end", "l1_state"][i])
        assert head >= 1 and model.goal_of(s, head - 1) == model.state_attrs[e]
        last = int(out["next", "l1_state"][i]) == e
        assert float(out["next", "option_reward"][i]) == float(last)
        assert float(out["mc_return"][i]) == pytest.approx(gamma ** int(out["run_steps_left"][i]))


@pytest.fixture(scope="module")
def agent():
    return run_loop("agent.success_fraction=0.25")


def test_the_loop_trains_on_successful_runs(agent):
    assert agent.planner.model.num_options >= 2
    assert agent.learner.num_updates > 0 and agent.success.drawn > 0
    assert agent.success.drawn <= 8 * agent.learner.num_updates  # round(0.25 * 32) per update at most


def test_every_replaced_row_is_a_step_of_a_run_that_reached_its_options_goal(agent):
    success = SuccessReplay(agent.replay, lambda: agent.planner.model, lambda: agent.qnet.num_heads,
                            fraction=1.0, gamma=agent.replay.gamma, seed=3)
    out = success.sample(256)
    assert success.drawn > 200  # all 256 but rows whose frames were overwritten
    check_rows(agent, out, success.drawn)


def test_draws_follow_the_options_need_not_the_rows(agent):
    # one option succeeds in every evaluation run, the others in none: a start state of the
    # strong one weighs floor = 0.1, of a failing one 1.1
    model = copy.deepcopy(agent.planner.model)
    success = SuccessReplay(agent.replay, lambda: model, lambda: agent.qnet.num_heads,
                            fraction=1.0, gamma=0.99, seed=4)
    success.rebuild()
    strong = int(success._table["head"][0]) - 1
    for o in range(model.num_options):
        model.eval_results[o].extend([o == strong] * 10)
    success.rebuild()
    table = success._table
    rows_per_head = Counter()
    for head, size in zip(table["head"].tolist(), table["size"].tolist()):
        rows_per_head[head] += size
    assert len(rows_per_head) >= 2
    drawn = Counter()
    for _ in range(20):
        drawn.update(success.sample(200)["head"].tolist())
    assert set(drawn) == set(rows_per_head)
    weight = Counter()  # an option is drawn once per start state it has, by its need
    for head in table["head"].tolist():
        weight[head] += 0.1 if head == strong + 1 else 1.1
    total, total_weight = sum(drawn.values()), sum(weight.values())
    for head, count in drawn.items():
        assert count / total == pytest.approx(weight[head] / total_weight, abs=0.05)
    assert drawn[strong + 1] / total < 0.5 * sum(table["head"] == strong + 1).item() / len(table["head"])
    # uniform draws would follow the rows, which are far from even
    assert max(rows_per_head.values()) > 3 * min(rows_per_head.values())


def test_rows_overwritten_since_the_rebuild_are_not_replayed():
    agent = run_loop("agent.success_fraction=1.0", "agent.replay.capacity=600", batches=8)
    success = agent.success
    success.rebuild()
    stale = {name: column.clone() for name, column in success._table.items()}
    collector = agent.make_collector(agent.collector.env, 100, 600)
    for batch in collector:  # overwrite the whole small buffer, without the updates that rebuild
        agent.replay.extend(tag_l1_states(batch, agent.planner.model))
    success._table, success._calls = stale, 1  # no rebuild at the next call: sample draws from the stale index
    kept = []
    for _ in range(10):
        before = success.drawn
        out = success.sample(32)
        check_rows(agent, out, success.drawn - before)
        kept.append(success.drawn - before)
    assert sum(kept) < 0.9 * 10 * 8  # of the 8 rows a batch draws from the stale index, the overwritten are dropped


def test_bad_arguments_are_refused(agent):
    with pytest.raises(ValueError, match="fraction"):
        SuccessReplay(agent.replay, lambda: agent.planner.model, lambda: 2, fraction=1.5)
    with pytest.raises(ValueError, match="rebuild_every"):
        SuccessReplay(agent.replay, lambda: agent.planner.model, lambda: 2, rebuild_every=0)
    with pytest.raises(ValueError, match="floor"):
        SuccessReplay(agent.replay, lambda: agent.planner.model, lambda: 2, floor=0.0)


def test_a_checkpoint_keeps_the_draws_and_the_index_is_rebuilt_on_load(agent):
    state = agent.state_dict()
    _, env, _, resumed = build_agent("env=toy_mr", "agent.learner.learning_starts=300", "agent.success_fraction=0.25")
    resumed.load_state_dict(state)
    assert torch.equal(resumed.success.generator.get_state(), agent.success.generator.get_state())
    assert resumed.success._calls == 0 and resumed.success._table is None  # rebuilt at its first batch
    env.close()


def test_the_uniform_rows_go_through_then_and_the_successful_rows_keep_their_option(agent):
    seen = []

    def then(rows):
        seen.append(rows.shape[0])
        rows.get("head").fill_(0)  # in place: must reach the batch
        return rows

    success = SuccessReplay(agent.replay, lambda: agent.planner.model, lambda: agent.qnet.num_heads,
                            fraction=0.25, gamma=agent.replay.gamma, seed=5, then=then)
    out = success.sample(32)
    n = success.drawn
    assert 0 < n <= 8 and seen == [32 - n]
    assert (out["head"][n:] == 0).all()
    check_rows(agent, out, n)
