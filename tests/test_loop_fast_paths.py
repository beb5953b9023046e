"""The per-step fast paths of the training loop give the same results as the general paths."""
import copy

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.data import Binary, Categorical, Unbounded
from torchrl.envs.utils import check_env_specs

from daqn import fast_paths
from daqn.abstraction.projection import checked_projection
from daqn.agents.learner import DQNLearner, make_optimizer
from daqn.agents.loss import DDQNMMCLoss
from daqn.agents.policy import OptionGreedyPolicy, make_policy
from daqn.agents.qnet import GridMLP, make_q_module
from daqn.envs.factory import TrueStateInfoReader, make_env

OBS = (3, 4, 4)


def _q(capacity=8, heads=3, seed=0):
    torch.manual_seed(seed)
    q = make_q_module(GridMLP(OBS, hidden=(16, 16)), 4, capacity=capacity)
    q.module.ensure_heads(heads)
    return q


def _batch(n, heads, seed):
    g = torch.Generator().manual_seed(seed)
    obs = torch.randint(0, 2, (n, *OBS), generator=g, dtype=torch.uint8)
    nxt = torch.randint(0, 2, (n, *OBS), generator=g, dtype=torch.uint8)
    return TensorDict(
        observation=obs, head=torch.randint(0, heads, (n,), generator=g), action=torch.randint(0, 4, (n,), generator=g),
        mc_return=torch.rand(n, 1, generator=g),
        next=TensorDict(observation=nxt, option_reward=torch.rand(n, 1, generator=g),
                        option_done=torch.rand(n, 1, generator=g) < 0.2, batch_size=[n]),
        batch_size=[n],
    )


class _FixedReplay:
    def __init__(self, batches):
        self.batches = batches

    def __len__(self):
        return 10_000

    def sample(self, batch_size):
        return self.batches.pop(0).clone()


@pytest.mark.parametrize("optim", ["rmsprop", "adam"])
def test_head_narrowed_optimizer_step_is_bit_identical(optim):
    """Sparse head gradients and a step over heads 0..num_heads-1 leave every parameter and state
    equal to a dense backward and a full step."""
    learners = []
    for narrowed in (True, False):
        loss = DDQNMMCLoss(_q(heads=2), gamma=0.9, beta=0.1)
        learner = DQNLearner(loss, make_optimizer(loss.parameters(), optim, lr=1e-2), batch_size=8,
                             update_every=1, learning_starts=0, target_update_every=5)
        # sparse head gradients (on by size: the Atari stack's 74 MB, not this small one) against
        # the plain dense backward and optimizer.step() over all 8 heads
        learner.loss_module.value_network.module.sparse_head_grad = narrowed
        if not narrowed:
            learner._head_params = []
        learners.append(learner)
    assert len(learners[0]._head_params) == 2 and learners[0]._head_params[0][0].shape[0] == 8
    for step in range(12):
        if step == 6:  # a head discovered mid-run: the narrowed step widens with num_heads
            for learner in learners:
                learner.loss_module.value_network.module.ensure_heads(3)
        heads = 2 if step < 6 else 3
        for learner in learners:
            learner.step(_FixedReplay([_batch(8, heads, step)]), 1)
    narrowed, full = learners
    for (name, a), (_, b) in zip(narrowed.loss_module.named_parameters(), full.loss_module.named_parameters()):
        assert torch.equal(a, b), name
    assert narrowed.loss_module.value_network.module.head_weight.shape == (8, 4, 16)
    for pa, pb in zip(narrowed._params, full._params):
        sa, sb = narrowed.optimizer.state[pa], full.optimizer.state[pb]
        assert sa.keys() == sb.keys()
        for key in sa:
            assert torch.equal(torch.as_tensor(sa[key]), torch.as_tensor(sb[key])), key
            if torch.is_tensor(sa[key]) and sa[key].ndim:
                assert sa[key].shape == pa.shape  # state restored to the full shape
    # the heads never used kept their initial values
    init = _q(heads=2).module
    assert torch.equal(narrowed.loss_module.value_network.module.head_weight[3:], init.head_weight[3:])


def test_only_a_large_head_stack_gets_sparse_gradients():
    learners = []
    for q in (_q(capacity=8), make_q_module(GridMLP(OBS, hidden=(16, 16)), 2048, capacity=300)):  # 37.5 MiB
        loss = DDQNMMCLoss(q, gamma=0.9)
        learners.append(DQNLearner(loss, make_optimizer(loss.parameters(), "rmsprop")))
    small, big = learners
    assert small._head_params and big._head_params
    assert not small.loss_module.value_network.module.sparse_head_grad
    assert big.loss_module.value_network.module.sparse_head_grad


def test_weight_decay_disables_the_narrowed_step():
    loss = DDQNMMCLoss(_q(), gamma=0.9)
    opt = torch.optim.Adam(loss.parameters(), lr=1e-3, weight_decay=0.1)
    assert DQNLearner(loss, opt)._head_params == []


@pytest.mark.parametrize("mask_key", [None, "action_mask"])
def test_direct_policy_path_matches_the_sequential_path(mask_key):
    q = _q()
    fast = make_policy(q, Categorical(4), generator=torch.Generator().manual_seed(1), action_mask_key=mask_key)
    slow = make_policy(q, Categorical(4), generator=torch.Generator().manual_seed(1), action_mask_key=mask_key)
    assert isinstance(fast, OptionGreedyPolicy) and isinstance(fast, TensorDictSequential)
    for shape in ([], [5]):
        for i in range(10):
            g = torch.Generator().manual_seed(i)
            td = TensorDict(observation=torch.randint(0, 2, (*shape, *OBS), generator=g, dtype=torch.uint8),
                            head=torch.randint(0, 3, shape, generator=g), epsilon=torch.full(shape, 0.5),
                            batch_size=shape)
            if mask_key:  # the repeat guard's mask: some actions ruled out, never all
                mask = torch.rand(*shape, 4, generator=g) < 0.6
                td[mask_key] = mask | ~mask.any(-1, keepdim=True)
            a, b = fast(td.clone()), TensorDictSequential.forward(slow, td.clone())
            assert set(a.keys()) == set(b.keys()) >= {"action", "action_value", "chosen_action_value"}
            for key in a.keys():
                assert torch.equal(a[key], b[key]) and a[key].dtype == b[key].dtype, key


def test_policy_still_rejects_bad_input():
    policy = make_policy(_q(), Categorical(4))
    td = TensorDict(observation=torch.zeros(OBS, dtype=torch.uint8), head=torch.tensor(5), epsilon=torch.tensor(0.1))
    with pytest.raises(IndexError, match="option index out of range"):
        policy(td)
    td["head"], td["epsilon"] = torch.tensor(0), torch.tensor(1.5)
    with pytest.raises(ValueError, match=r"epsilon must lie in \[0, 1\]"):
        policy(td)


@pytest.mark.parametrize("fast", [True, False], ids=["fast", "fallback"])
def test_info_reader_casts_python_values_and_checks_shapes(fast, monkeypatch):
    monkeypatch.setattr(fast_paths, "ENABLED", fast)  # the public set must behave the same
    spec = {"room": Unbounded((), dtype=torch.int64), "keys_collected": Binary(n=2, shape=(2,), dtype=torch.bool)}
    reader = TrueStateInfoReader(list(spec), spec=spec)
    td = reader({"room": 3, "keys_collected": [True, False], "other": 1.0}, TensorDict())
    assert td["room"].dtype == torch.int64 and td["room"].item() == 3
    assert td["keys_collected"].tolist() == [True, False] and "other" not in td.keys()
    source = np.array([False, True])
    td = reader({"keys_collected": source}, TensorDict())
    source[0] = True  # the env may reuse its array: the tensordict holds a copy
    assert td["keys_collected"].tolist() == [False, True] and td["room"].item() == 0  # missing -> zero
    with pytest.raises(ValueError, match="keys_collected"):
        reader({"room": 1, "keys_collected": [True, False, True]}, TensorDict())


def test_env_step_writes_the_contract_keys():
    env = make_env("four_rooms", seed=0, step_cap=3)
    td = env.rollout(5)
    assert td["next", "abstract"].dtype == torch.int64 and td["next", "predicates"].dtype == torch.bool
    assert not td["next", "option_truncated"].any()  # no planner keys: every step starts an option
    assert td["next", "option_reward"].dtype == torch.float32 and td["next", "option_done"].shape == (5, 1)
    check_env_specs(env)  # the unvalidated sets still match the specs
    proj = copy.copy(env.projection)
    with pytest.raises(ValueError, match="outside its domain"):
        checked_projection(proj, {"room": np.int64(99), "keys_held": np.int64(0),
                                  "keys_collected": np.zeros(proj.num_keys, bool),
                                  "doors_opened": np.zeros(proj.num_doors, bool)})

