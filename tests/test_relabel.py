"""OptionRelabeler: transitions replayed for another option of the same abstract state.

The model is a real FactoredModel with three abstract states, (0, 0) -> (1, 0) by option 0 and
(0, 0) -> (0, 1) by option 1; batches are hand-made so every relabelled reward and Monte-Carlo
return can be checked against the rule: reward 1 iff F(s') is the new option's goal, return
gamma ** steps_left iff the run ended in that goal.
"""
from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from daqn.agents.relabel import OptionRelabeler, tag_l1_states
from daqn.planner.model import FactoredModel, diff_between

sys.path.insert(0, str(Path(__file__).resolve().parent))
from cli import build_agent  # noqa: E402

GAMMA = 0.5


def chain_model():
    m = FactoredModel(num_attributes=2, num_predicates=1)
    for attrs in ((0, 0), (1, 0), (0, 1)):
        m.add_state(attrs, (False,))
    m.add_option(diff_between((0, 0), (1, 0)), (False,))  # option 0: head 1, goal of state 0 is state 1
    m.add_option(diff_between((0, 0), (0, 1)), (False,))  # option 1: head 2, goal of state 0 is state 2
    return m


def batch_of(rows):
    """rows: (head, l1_state, next l1_state, run end l1_state, steps_left, own reward, own mc)."""
    cols = list(zip(*rows))
    n = len(rows)
    return TensorDict({
        "head": torch.tensor(cols[0]),
        "l1_state": torch.tensor(cols[1]),
        "run_end": {"l1_state": torch.tensor(cols[3])},
        "run_steps_left": torch.tensor(cols[4]),
        "mc_return": torch.tensor(cols[6], dtype=torch.float32).unsqueeze(-1),
        "next": {"l1_state": torch.tensor(cols[2]),
                 "option_reward": torch.tensor(cols[5], dtype=torch.float32).unsqueeze(-1)},
    }, [n])


def test_every_relabelled_row_follows_the_goal_rule():
    model = chain_model()
    rows = [
        (0, 0, 0, 1, 2, 0.0, 0.0),   # explore run in state 0, mid-run, the run later reached state 1
        (0, 0, 1, 1, 0, 0.0, 0.0),   # its last step
        (2, 0, 2, 2, 0, 1.0, 1.0),   # option 1 succeeding
        (1, 0, 0, 2, 3, 0.0, 0.0),   # option 0 mid-run, the run ended in option 1's goal
    ] * 50
    batch = batch_of(rows)
    relabel = OptionRelabeler(model, num_heads=lambda: 3, fraction=1.0, gamma=GAMMA, seed=0)
    out = relabel(batch)
    assert relabel.relabelled == len(rows)
    heads = out["head"].tolist()
    assert set(heads) == {1, 2}  # both options apply at state 0; the explore head is never a target
    for (head0, s, nxt, end, left, _, _), head, r, mc in zip(
            rows, heads, out["next", "option_reward"].view(-1).tolist(), out["mc_return"].view(-1).tolist()):
        goal = model.goal_of(s, head - 1)
        assert r == float(model.state_attrs[nxt] == goal)
        assert mc == pytest.approx(GAMMA ** left if model.state_attrs[end] == goal else 0.0)


def test_unknown_states_missing_heads_and_fraction_zero_leave_rows_alone():
    model = chain_model()
    rows = [(0, -1, -1, -1, 0, 0.0, 0.0), (0, 1, 1, 1, 4, 0.0, 0.0), (2, 0, 1, 1, 0, 0.0, 0.0)]
    # state 1 has no applicable option; with 2 heads only option 0 (head 1) may be chosen
    out = OptionRelabeler(model, num_heads=lambda: 2, fraction=1.0, gamma=GAMMA, seed=0)(batch_of(rows))
    assert out["head"].tolist() == [0, 0, 1]
    assert out["next", "option_reward"].view(-1).tolist() == [0.0, 0.0, 1.0]
    assert out["mc_return"].view(-1).tolist() == [0.0, 0.0, 1.0]
    before = batch_of(rows)
    same = OptionRelabeler(model, num_heads=lambda: 3, fraction=0.0)(batch_of(rows))
    assert (same == before).all()
    with pytest.raises(ValueError, match="fraction"):
        OptionRelabeler(model, num_heads=lambda: 3, fraction=1.5)


def test_fraction_sets_the_share_of_relabelled_rows():
    model = chain_model()
    relabel = OptionRelabeler(model, num_heads=lambda: 3, fraction=0.25, gamma=GAMMA, seed=1)
    relabel(batch_of([(0, 0, 0, 0, 1, 0.0, 0.0)] * 4000))
    assert relabel.relabelled / 4000 == pytest.approx(0.25, abs=0.03)


def test_tag_l1_states_maps_start_and_next_abstract_to_planner_indices():
    model = chain_model()
    batch = TensorDict({"option_start": torch.tensor([[0, 0], [0, 0], [1, 0]]),
                        "next": {"abstract": torch.tensor([[0, 0], [0, 1], [5, 5]])}}, [3])
    tag_l1_states(batch, model)
    assert batch["l1_state"].tolist() == [0, 0, 1]
    assert batch["next", "l1_state"].tolist() == [0, 2, -1]


def test_daqn_agent_stores_planner_indices_and_trains_relabelled_batches():
    """A real DAQN loop on Toy MR (its sectors give options within a few hundred frames): the
    replay's state indices obey the option-run invariants (constant inside a run, the run's end
    state at its last step) and updates relabel."""
    torch.manual_seed(0)
    _, env, _, agent = build_agent("env=toy_mr", "agent.relabel_fraction=0.5", "agent.learner.learning_starts=300")
    for _, batch in zip(range(15), agent.make_collector(env, 100, 1500)):
        agent.observe(batch)
    assert agent.planner.model.num_options >= 1
    assert agent.learner.num_updates > 0 and agent.relabel.relabelled > 0
    sample = agent.replay.sample(2000)
    start, nxt = sample["l1_state"], sample["next", "l1_state"]
    end, left = sample["run_end", "l1_state"], sample["run_steps_left"]
    assert (start >= 0).all() and (nxt >= 0).all()
    last = left == 0
    assert (nxt[last] == end[last]).all()
    assert (nxt[~last] == start[~last]).all()  # the abstract state is constant inside a run
    changed = sample["next", "option_done"].view(-1) & ~sample["next", "done"].view(-1)
    assert (start[changed] != nxt[changed]).all()
    env.close()
