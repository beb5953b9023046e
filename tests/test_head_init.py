"""Sibling head warm start (``agent.network.head_init=sibling``).

The sibling rule runs on a real FactoredModel shaped like Toy MR's abstraction (room and sector
joint, keys held, key bits); the warm start on a real DAQNAgent built from the Hydra config, with
options discovered through the planner's own ``record``.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from daqn.agents.head_init import sibling_option
from daqn.planner.model import FactoredModel, diff_between

sys.path.insert(0, str(Path(__file__).resolve().parent))
from cli import build_agent  # noqa: E402

JOINT = ((0, 1),)  # room, sector


def toy_model():
    """Attributes (room, sector, keys held, key 1, key 3)."""
    m = FactoredModel(num_attributes=5, num_predicates=1)
    add = lambda a, b, pred=False: m.add_option(diff_between(a, b, JOINT), (pred,))  # noqa: E731
    opts = {
        "key1 holding 0": add((5, 0, 0, 0, 0), (5, 0, 1, 1, 0)),
        "room 5 s0->1": add((5, 0, 0, 0, 0), (5, 1, 0, 0, 0)),
        "key1 holding 1, untried sibling": add((5, 0, 1, 0, 0), (5, 0, 2, 1, 0), pred=True),
        "key1 holding 1": add((5, 0, 1, 0, 0), (5, 0, 2, 1, 0)),
        "room 9 s0->1": add((9, 0, 0, 0, 0), (9, 1, 0, 0, 0)),
        "room 5 s0->1, other predicate": add((5, 0, 0, 0, 0), (5, 1, 0, 0, 0), pred=True),
        "key3 holding 1": add((5, 0, 1, 0, 0), (5, 0, 2, 0, 1)),
        "room 5 s0->2": add((5, 0, 0, 0, 0), (5, 2, 0, 0, 0)),
    }
    for name in ("key1 holding 0", "room 5 s0->1", "room 9 s0->1"):
        o = opts[name]
        m.record_outcome(o, m.option_diff[o], reward=0.0, terminal=False)
    return m, opts


def test_siblings_are_the_same_move_under_another_inventory_or_predicate():
    m, o = toy_model()
    sib = {name: sibling_option(m, idx, JOINT) for name, idx in o.items()}
    assert sib["key1 holding 1"] == o["key1 holding 0"]  # keys 1->2 learns from keys 0->1
    assert sib["key1 holding 1, untried sibling"] == o["key1 holding 0"]
    assert sib["room 5 s0->1, other predicate"] == o["room 5 s0->1"]
    assert sib["room 9 s0->1"] is None  # same sector move, another room: a different location
    assert sib["key3 holding 1"] is None  # another key's bit
    assert sib["room 5 s0->2"] is None  # another move out of the same sector
    assert sib["key1 holding 0"] is None and sib["room 5 s0->1"] is None  # nothing earlier
    # without the joint groups "room 9 s0->1" would copy room 5's move: the location guard matters
    assert sibling_option(m, o["room 9 s0->1"], ()) == o["room 5 s0->1"]
    # an option that was never tried is not a source: "key1 holding 1" prefers the tried one
    m.record_outcome(o["key1 holding 1, untried sibling"], (), reward=0.0, terminal=False)
    for _ in range(3):
        m.record_outcome(o["key1 holding 1, untried sibling"], (), reward=0.0, terminal=False)
    assert sibling_option(m, o["key1 holding 1"], JOINT) == o["key1 holding 1, untried sibling"]  # more identical triples


def _discover(agent, start, end):
    """Record one explore run ``start -> end`` through the planner, as the collector does."""
    planner = agent.planner
    preds = np.zeros(planner.model.num_predicates, bool)
    choice = planner.choice_for(start, preds, option=-1)
    planner.record(choice, reward=0.0, end_abstract=end, end_predicates=preds, terminal=False)
    return planner.model.num_options - 1


def _heads(agent):
    lm = agent.learner.loss_module
    return (lm.value_network_params["module", "head_weight"], lm.target_value_network_params["module", "head_weight"],
            lm.value_network_params["module", "head_bias"])


STEP = TensorDict({"head": torch.zeros(1, dtype=torch.int64)}, [1])  # what the allocator reads


# the paper's option triples: "pick up key 0" holding none and holding one key are two options
# (counted differences, agent=daqn's on Toy MR, make them one)
PAPER_DIFFS = ("agent.planner.option_diffs=absolute",)


def _key_pickups(agent, train_first=lambda o: None):
    """Option o1 "pick up key 0 holding none" (its head allocated, tried once, then
    ``train_first(o1)``) and, discovered after it, o2 "the same holding one key"."""
    spec = agent.spec
    start = np.zeros(spec.num_attributes, np.int64)
    first_key = start.copy()
    first_key[spec.index("keys_held")], first_key[spec.index("key_0")] = 1, 1
    o1 = _discover(agent, start, first_key)
    agent.heads(STEP)
    agent.planner.model.record_outcome(o1, agent.planner.model.option_diff[o1], 0.0, False)
    train_first(o1)
    holding, second = start.copy(), first_key.copy()
    holding[spec.index("keys_held")], second[spec.index("keys_held")] = 1, 2
    return o1, _discover(agent, holding, second)


@pytest.mark.parametrize("head_init", ["sibling", "fresh"])
def test_new_option_head_starts_from_its_siblings_head(head_init):
    torch.manual_seed(0)
    _, env, _, agent = build_agent("env=toy_mr", f"agent.network.head_init={head_init}", *PAPER_DIFFS)
    weight, target, bias = _heads(agent)

    def train(o1):  # head o1 + 1 trained "by hand", its target copy synced
        with torch.no_grad():
            weight[o1 + 1] += 1.0
            bias[o1 + 1] += 1.0
            target[o1 + 1] = weight[o1 + 1]

    o1, o2 = _key_pickups(agent, train)
    agent.heads(STEP)  # o2's head is set up on the next policy step
    same = torch.equal(weight[o2 + 1], weight[o1 + 1]) and torch.equal(bias[o2 + 1], bias[o1 + 1])
    assert same == (head_init == "sibling")
    assert torch.equal(target[o2 + 1], weight[o1 + 1]) == (head_init == "sibling")  # target copied too
    assert agent.heads.copied == ({o2: o1} if head_init == "sibling" else {})
    _, env2, _, resumed = build_agent("env=toy_mr", f"agent.network.head_init={head_init}", *PAPER_DIFFS)
    resumed.load_state_dict(agent.state_dict(replay_max_bytes=0))
    assert resumed.heads.copied == agent.heads.copied  # the record of copies survives a resume
    env.close()
    env2.close()


def test_evaluation_never_copies_heads():
    """Options found during evaluation are undone afterwards, so its allocator sets up no head;
    the training allocator copies at its next step."""
    torch.manual_seed(0)
    _, env, eval_env, agent = build_agent("env=toy_mr", "agent.network.head_init=sibling", *PAPER_DIFFS)
    o1, o2 = _key_pickups(agent)
    agent.evaluate(eval_env, frames=50)
    weight = _heads(agent)[0]
    assert agent.heads.copied == {} and not torch.equal(weight[o2 + 1], weight[o1 + 1])
    agent.heads(STEP)
    assert agent.heads.copied == {o2: o1} and torch.equal(weight[o2 + 1], weight[o1 + 1])
    env.close()
    eval_env.close()


def test_unknown_head_init_is_refused():
    from hydra.errors import InstantiationException

    with pytest.raises(InstantiationException, match="head_init='copy' is unknown; choose one of fresh, sibling"):
        build_agent("env=toy_mr", "agent.network.head_init=copy")


def test_a_head_init_strategy_of_your_own_decides_what_a_new_head_copies():
    """The allocator asks its strategy (daqn/agents/strategies.py) which trained head a new option's
    head copies: here every later option copies option 0's, which no sibling rule would give."""
    from daqn.agents.strategies import FreshHeads

    class FromTheFirstOption(FreshHeads):
        name = "first_option"

        def start_from(self, model, option, joint=()):
            return 0 if option > 0 else None

    torch.manual_seed(0)
    _, env, _, agent = build_agent("env=toy_mr")
    agent.heads.head_init = FromTheFirstOption()
    spec = agent.spec
    start = np.zeros(spec.num_attributes, np.int64)
    key, moved = start.copy(), start.copy()
    key[spec.index("keys_held")], key[spec.index("key_0")] = 1, 1
    moved[spec.index("sector")] = 1
    first = _discover(agent, start, key)
    agent.heads(STEP)
    later = _discover(agent, start, moved)  # a move, no sibling of the key pickup
    agent.heads(STEP)
    weight = _heads(agent)[0]
    assert first == 0 and agent.heads.copied == {later: 0}
    assert torch.equal(weight[later + 1], weight[1]) and not torch.equal(weight[later + 1], weight[later + 2])
    env.close()
