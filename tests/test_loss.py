"""DDQNMMCLoss against a hand computation on a tiny batch with known weights."""
import pytest
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.objectives import HardUpdate

from daqn.agents.loss import DDQNMMCLoss
from daqn.agents.qnet import make_q_module

# A bare loss has no target updater attached (the learner attaches HardUpdate); that warning is expected here.
pytestmark = pytest.mark.filterwarnings("ignore:No target network updater")

# Trunk = identity 2x2 linear layer, so Q_k(x) = W_k x + b_k with the heads below.
ONLINE_W = [[[1, 0], [0, 1]], [[0.5, 2], [1, -1]], [[-1, 1], [2, 0.5]]]
ONLINE_B = [[0, 0], [0.1, -0.2], [0, 0.3]]
TARGET_W = [[[0.5, 1], [1, 0]], [[1, 1], [0, 3]], [[0, 0], [1, 1]]]
TARGET_B = [[0.2, 0], [0, 0.5], [1, 1]]
# (obs, head, action, next_obs, option_reward, option_done, option_truncated, mc_return)
BATCH = [
    ((1, 0), 1, 0, (0, 1), 0.0, False, False, 0.5),
    ((0, 1), 2, 1, (1, 1), 1.0, True, False, 1.0),  # terminal: no bootstrap
    ((1, 1), 1, 1, (1, 0), 0.0, False, True, 0.0),  # truncated: still bootstraps
    ((2, 0), 0, 0, (0, 2), 0.5, False, False, 0.2),
]
GAMMA, BETA = 0.9, 0.25


def hand_q(w, b, x):
    return [w[a][0] * x[0] + w[a][1] * x[1] + b[a] for a in range(2)]


def hand_targets(double_dqn=True, beta=BETA, rewards=None, dones=None, alpha=0.0):
    preds, targets = [], []
    for i, (obs, k, a, nxt, r, done, _, mc) in enumerate(BATCH):
        r = r if rewards is None else rewards[i]
        done = done if dones is None else dones[i]
        preds.append(hand_q(ONLINE_W[k], ONLINE_B[k], obs)[a])
        q_online_next = hand_q(ONLINE_W[k], ONLINE_B[k], nxt)
        q_target_next = hand_q(TARGET_W[k], TARGET_B[k], nxt)
        if double_dqn:
            next_value = q_target_next[max(range(2), key=lambda j: q_online_next[j])]
        else:
            next_value = max(q_target_next)
        y = r + GAMMA * (0.0 if done else 1.0) * next_value
        q_target_now = hand_q(TARGET_W[k], TARGET_B[k], obs)
        y -= alpha * (max(q_target_now) - q_target_now[a])  # advantage learning
        targets.append((1 - beta) * y + beta * mc)
    return preds, targets


def huber(d):
    return 0.5 * d * d if abs(d) < 1 else abs(d) - 0.5


def make_loss(**kw):
    trunk = nn.Linear(2, 2)
    trunk.feature_dim = 2
    q = make_q_module(trunk, num_actions=2, capacity=4)
    q.module.ensure_heads(3)
    loss = DDQNMMCLoss(q, gamma=GAMMA, **{"beta": BETA, **kw})
    with torch.no_grad():
        for params, w, b in ((loss.value_network_params, ONLINE_W, ONLINE_B),
                             (loss.target_value_network_params, TARGET_W, TARGET_B)):
            params["module", "trunk", "weight"].data.copy_(torch.eye(2))
            params["module", "trunk", "bias"].data.zero_()
            params["module", "head_weight"].data[:3] = torch.tensor(w)
            params["module", "head_bias"].data[:3] = torch.tensor(b)
    return loss, q


def make_batch():
    col = lambda j, dtype: torch.tensor([row[j] for row in BATCH], dtype=dtype)
    n = len(BATCH)
    return TensorDict(
        observation=col(0, torch.float32), head=col(1, torch.long), action=col(2, torch.long),
        mc_return=col(7, torch.float32).unsqueeze(-1),
        next=TensorDict(
            observation=col(3, torch.float32),
            option_reward=col(4, torch.float32).unsqueeze(-1),
            option_done=col(5, torch.bool).unsqueeze(-1),
            option_truncated=col(6, torch.bool).unsqueeze(-1),
            batch_size=[n],
        ),
        batch_size=[n],
    )


def test_ddqn_mmc_huber_loss_matches_hand_computation():
    loss, _ = make_loss()
    td = make_batch()
    out = loss(td)
    preds, targets = hand_targets()
    expected = sum(huber(p - t) for p, t in zip(preds, targets)) / len(BATCH)
    assert out["loss"].item() == pytest.approx(expected, rel=1e-5)
    assert out["q_mean"].item() == pytest.approx(sum(preds) / len(preds), rel=1e-5)
    torch.testing.assert_close(td["td_error"], torch.tensor([abs(p - t) for p, t in zip(preds, targets)]))
    # the hand batch exercises both Huber branches and a DDQN target that differs from max
    assert any(abs(p - t) >= 1 for p, t in zip(preds, targets)) and any(abs(p - t) < 1 for p, t in zip(preds, targets))
    assert hand_targets(double_dqn=True) != hand_targets(double_dqn=False)


def test_plain_max_target_and_l2_without_mc_mixing():
    loss, _ = make_loss(double_dqn=False, beta=0.0, loss_function="l2")
    preds, targets = hand_targets(double_dqn=False, beta=0.0)
    expected = sum((p - t) ** 2 for p, t in zip(preds, targets)) / len(BATCH)
    assert loss(make_batch())["loss"].item() == pytest.approx(expected, rel=1e-5)


def test_action_gap_subtracts_alpha_times_the_target_advantage():
    loss, _ = make_loss(action_gap=0.5)
    preds, targets = hand_targets(alpha=0.5)
    expected = sum(huber(p - t) for p, t in zip(preds, targets)) / len(BATCH)
    assert loss(make_batch())["loss"].item() == pytest.approx(expected, rel=1e-5)
    # the batch has samples whose action is not the target's argmax, so alpha changes the targets
    assert hand_targets(alpha=0.5)[1] != pytest.approx(hand_targets()[1])


def test_terminal_masks_bootstrap_but_truncation_does_not():
    loss, _ = make_loss()
    base = loss(make_batch())["loss"].item()
    td = make_batch()
    td["next", "option_truncated"] = ~td["next", "option_truncated"]
    assert loss(td)["loss"].item() == pytest.approx(base, rel=1e-6)
    td = make_batch()
    td["next", "option_done"][2] = True  # make the truncated sample terminal instead
    dones = [row[5] for row in BATCH]
    dones[2] = True
    preds, targets = hand_targets(dones=dones)
    expected = sum(huber(p - t) for p, t in zip(preds, targets)) / len(BATCH)
    assert loss(td)["loss"].item() == pytest.approx(expected, rel=1e-5)
    assert expected != pytest.approx(base)


def test_set_keys_gives_the_env_reward_baseline():
    loss, _ = make_loss()
    loss.set_keys(reward=("next", "reward"), terminated=("next", "terminated"))
    env_rewards, env_dones = [2.0, 0.0, -1.0, 0.0], [False, False, False, True]
    td = make_batch()
    td["next", "reward"] = torch.tensor(env_rewards).unsqueeze(-1)
    td["next", "terminated"] = torch.tensor(env_dones).unsqueeze(-1)
    preds, targets = hand_targets(rewards=env_rewards, dones=env_dones)
    expected = sum(huber(p - t) for p, t in zip(preds, targets)) / len(BATCH)
    assert loss(td)["loss"].item() == pytest.approx(expected, rel=1e-5)
    assert ("next", "reward") in loss.in_keys and ("next", "option_reward") not in loss.in_keys
    with pytest.raises(ValueError, match="not an accepted tensordict key"):
        loss.set_keys(rewards="r")
    td = make_batch()
    del td["next", "option_reward"]
    with pytest.raises(KeyError, match="reward"):
        loss(td)


def test_gradient_reaches_only_the_batch_heads_and_never_the_target():
    loss, q = make_loss()
    td = make_batch()[[0, 2]]  # option 1 only
    loss(td)["loss"].backward()
    grad = q.module.head_weight.grad.abs().sum(dim=(1, 2))
    assert grad[1] > 0 and grad[[0, 2, 3]].eq(0).all()
    assert q.module.trunk.weight.grad.abs().sum() > 0
    assert all(not p.requires_grad for p in loss.target_value_network_params.values(True, True))


def test_hard_update_copies_online_into_target():
    loss, _ = make_loss()
    HardUpdate(loss, value_network_update_interval=1).step()
    online, target = loss.value_network_params, loss.target_value_network_params
    for key in online.keys(True, True):
        torch.testing.assert_close(online[key].data, target[key].data)
    preds, _ = hand_targets()
    # with target == online, DDQN evaluates the online argmax with the online net
    td = make_batch()
    loss(td)
    row = BATCH[0]
    q_next = hand_q(ONLINE_W[row[1]], ONLINE_B[row[1]], row[3])
    y = (1 - BETA) * (row[4] + GAMMA * max(q_next)) + BETA * row[7]
    assert td["td_error"][0].item() == pytest.approx(abs(preds[0] - y), rel=1e-5)


def test_bad_arguments_raise_clear_errors():
    _, q = make_loss()
    with pytest.raises(ValueError, match="gamma"):
        DDQNMMCLoss(q, gamma=1.5)
    with pytest.raises(ValueError, match="beta"):
        DDQNMMCLoss(q, beta=-0.1)
    with pytest.raises(ValueError, match="action_gap"):
        DDQNMMCLoss(q, action_gap=1.0)
    with pytest.raises(ValueError, match="loss_function"):
        DDQNMMCLoss(q, loss_function="huber")
    with pytest.raises(ValueError, match="delay_value"):
        DDQNMMCLoss(q, delay_value=False, double_dqn=True)
    loss, _ = make_loss()
    td = make_batch()
    td["action"][0] = 2
    with pytest.raises(IndexError, match="2 actions"):
        loss(td)
    td = make_batch()
    td["action"] = td["action"].float()
    with pytest.raises(TypeError, match="int64"):
        loss(td)


def four_rooms_rollout(steps=40, seed=0):
    """A real Four Rooms episode (random actions, truncated at ``steps``) with one Q head."""
    from daqn.envs import make_env

    env = make_env("four_rooms", seed=seed, max_steps=steps)
    try:
        torch.manual_seed(seed)
        td = env.rollout(steps, break_when_any_done=True)
    finally:
        env.close()
    assert td["next", "done"][-1].all()  # Reward2GoTransform needs whole episodes
    td["head"] = torch.zeros(td.shape, dtype=torch.long)  # daqn's planner writes it; one head here
    return td


def test_trains_on_a_stock_replay_buffer_with_reward2go_mc_returns():
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
    from torchrl.envs.transforms import Reward2GoTransform

    from daqn.agents.qnet import GridMLP

    rollout = four_rooms_rollout()
    rollout["next", "reward"][-1] = 1.0  # a reward to return-to-go (random walks rarely reach the goal)
    r2g = Reward2GoTransform(gamma=GAMMA, in_keys=[("next", "reward")], out_keys=["mc_return"], done_key="done")
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(1000), batch_size=16, transform=r2g)
    rb.extend(rollout)
    mc = rb.storage[: len(rollout)]["mc_return"].squeeze(-1)
    torch.testing.assert_close(mc, GAMMA ** torch.arange(len(rollout) - 1, -1, -1, dtype=torch.float32))

    q = make_q_module(GridMLP(tuple(rollout["observation"].shape[1:]), hidden=(32,)), num_actions=4, capacity=2)
    loss = DDQNMMCLoss(q, gamma=GAMMA, beta=BETA)
    loss.set_keys(reward=("next", "reward"), terminated=("next", "terminated"))
    optim = torch.optim.Adam(loss.parameters(), lr=1e-2)
    before = loss.value_network_params.clone().detach()
    target_before = loss.target_value_network_params.clone().detach()
    for _ in range(3):
        sample = rb.sample()
        out = loss(sample)
        assert torch.isfinite(out["loss"]) and out["loss"] > 0
        assert sample["td_error"].shape == (16,)
        optim.zero_grad()
        out["loss"].backward()
        optim.step()
    after = loss.value_network_params.detach()
    assert any(not torch.equal(before[k], after[k]) for k in before.keys(True, True))
    assert all(torch.equal(target_before[k], loss.target_value_network_params[k])
               for k in target_before.keys(True, True))  # only HardUpdate moves the target


def test_a_sample_without_option_or_mc_return_names_them_and_how_to_make_them():
    from daqn.agents.loss import MissingKeysError
    from daqn.agents.qnet import GridMLP

    rollout = four_rooms_rollout(steps=8)
    q = make_q_module(GridMLP(tuple(rollout["observation"].shape[1:]), hidden=(8,)), num_actions=4, capacity=2)
    loss = DDQNMMCLoss(q)
    for drop, expected in (("mc_return", "Reward2GoTransform"), ("head", "planner")):
        td = rollout.clone()
        td["mc_return"] = torch.zeros(td.shape)
        del td[drop]
        with pytest.raises(KeyError, match=expected) as err:
            loss(td)
        assert isinstance(err.value, MissingKeysError) and repr(drop) in str(err.value).splitlines()[0]
    td = rollout.exclude("head")  # both missing: both named
    with pytest.raises(KeyError) as err:
        loss(td)
    first = str(err.value).splitlines()[0]
    assert "'head'" in first and "'mc_return'" in first
    td = rollout.clone()
    td["mc_return"] = torch.zeros(td.shape)
    del td["next", "observation"]
    with pytest.raises(KeyError, match="value network"):
        loss(td)


def test_make_value_estimator_refuses_with_the_reason():
    from torchrl.objectives import ValueEstimators

    loss, _ = make_loss()
    assert DDQNMMCLoss.default_value_estimator is None
    for value_type in (None, ValueEstimators.TD0, ValueEstimators.TDLambda):
        with pytest.raises(NotImplementedError, match="mixed Monte-Carlo.*Reward2GoTransform.*DQNLoss"):
            loss.make_value_estimator(value_type)
    with pytest.raises(NotImplementedError, match="no TorchRL value estimator"):
        loss.value_estimator  # noqa: B018 - the property builds the default estimator


def test_a_convolutional_network_scores_s_next_in_its_own_no_grad_pass_with_the_same_loss():
    class ConvTrunk(nn.Module):  # a conv over a 1x2 "frame": the loss sees a Conv module
        feature_dim = 2

        def __init__(self):
            super().__init__()
            self.conv = nn.Conv1d(1, 1, kernel_size=1)

        def forward(self, x):
            return self.conv(x.unsqueeze(-2)).squeeze(-2)

    torch.manual_seed(0)
    q = make_q_module(ConvTrunk(), num_actions=2, capacity=4)
    q.module.ensure_heads(3)
    loss = DDQNMMCLoss(q, gamma=GAMMA, beta=BETA)
    assert not loss.joint_next_pass and make_loss()[0].joint_next_pass
    separate = loss(make_batch())["loss"]
    separate.backward()
    grads = [p.grad.clone() for p in loss.value_network_params.values(True, True) if p.grad is not None]
    loss.value_network_params.apply(lambda p: p.grad.zero_() if p.grad is not None else None)
    loss.joint_next_pass = True
    joint = loss(make_batch())["loss"]
    joint.backward()
    assert torch.allclose(separate, joint)
    assert all(torch.allclose(a, p.grad) for a, p in
               zip(grads, [p for p in loss.value_network_params.values(True, True) if p.grad is not None]))
