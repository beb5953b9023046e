"""Seconds-long learning check: one head learns to reach the exit of a 5x5 room."""
import io
import time

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Categorical, LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers import RandomSampler

from daqn.agents import DDQNMMCLoss, DQNLearner, GridMLP, make_optimizer, make_policy, make_q_module
from daqn.agents.optim import CenteredRMSprop

SIZE = 5
MOVES = np.array([(0, -1), (0, 1), (-1, 0), (1, 0)])  # up, down, left, right as (dx, dy)
STEP_CAP = 20
GAMMA = 0.95


class OneRoom:
    """Deterministic 5x5 room; planes: 0 agent, 1 exit cell, 2 empty (walls plane of the real grid obs)."""

    def __init__(self, goal, rng):
        self.goal = np.array(goal)
        self.rng = rng

    def reset(self):
        while True:
            self.pos = self.rng.integers(0, SIZE, size=2)
            if not (self.pos == self.goal).all():
                return self.obs()

    def obs(self):
        planes = np.zeros((3, SIZE, SIZE), dtype=np.uint8)
        planes[0, self.pos[1], self.pos[0]] = 1
        planes[1, self.goal[1], self.goal[0]] = 1
        return torch.from_numpy(planes)

    def step(self, action):
        self.pos = np.clip(self.pos + MOVES[action], 0, SIZE - 1)
        reached = bool((self.pos == self.goal).all())
        return self.obs(), float(reached), reached


def run_episode(env, policy, option, epsilon):
    obs, steps = env.reset(), []
    for t in range(STEP_CAP):
        td = TensorDict(observation=obs, head=torch.tensor(option), epsilon=torch.tensor(epsilon))
        action = int(policy(td)["action"])
        next_obs, reward, done = env.step(action)
        steps.append((obs, action, next_obs, reward, done, t + 1 == STEP_CAP and not done))
        obs = next_obs
        if done:
            break
    return steps


def to_transitions(steps, option):
    """Stack an option episode with its discounted MC return of the option reward."""
    returns, g = [], 0.0
    for *_, reward, _, _ in reversed(steps):
        g = reward + GAMMA * g
        returns.append(g)
    returns.reverse()
    n = len(steps)
    return TensorDict(
        observation=torch.stack([s[0] for s in steps]),
        head=torch.full((n,), option, dtype=torch.long),
        action=torch.tensor([s[1] for s in steps]),
        mc_return=torch.tensor(returns, dtype=torch.float32).unsqueeze(-1),
        next=TensorDict(
            observation=torch.stack([s[2] for s in steps]),
            option_reward=torch.tensor([s[3] for s in steps], dtype=torch.float32).unsqueeze(-1),
            option_done=torch.tensor([s[4] for s in steps]).unsqueeze(-1),
            option_truncated=torch.tensor([s[5] for s in steps]).unsqueeze(-1),
            batch_size=[n],
        ),
        batch_size=[n],
    )


def test_exit_head_learns_to_reach_the_exit():
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    env = OneRoom(goal=(4, 4), rng=rng)
    q_module = make_q_module(GridMLP((3, SIZE, SIZE), hidden=(64, 64)), num_actions=4, capacity=4)
    q_module.module.ensure_heads(2)  # head 0 explore (unused here), head 1 "reach the exit"
    policy = make_policy(q_module, Categorical(4), generator=torch.Generator().manual_seed(0))
    loss = DDQNMMCLoss(q_module, gamma=GAMMA, beta=0.1)
    learner = DQNLearner(
        loss, make_optimizer(loss.parameters(), "adam", lr=1e-3), batch_size=32, update_every=2,
        learning_starts=200, target_update_every=200, grad_clip=10.0,
    )
    replay = TensorDictReplayBuffer(storage=LazyTensorStorage(5000), sampler=RandomSampler())

    def greedy_success_rate(runs):
        successes = sum(run_episode(env, policy, 1, 0.01)[-1][4] for _ in range(runs))
        return successes / runs

    start = time.perf_counter()
    before = greedy_success_rate(20)
    frames, losses = 0, []
    while frames < 1600:
        epsilon = max(0.1, 1.0 - frames / 1000)
        episode = to_transitions(run_episode(env, policy, 1, epsilon), option=1)
        replay.extend(episode)
        frames += len(episode)
        stats = learner.step(replay, new_frames=len(episode))
        if stats is not None:
            losses.append(stats["loss"])
    after = greedy_success_rate(20)
    elapsed = time.perf_counter() - start
    print(f"success before {before:.2f} after {after:.2f}, updates {learner.num_updates}, "
          f"target copies {learner.num_target_updates}, {elapsed:.1f}s")
    assert learner.num_updates > 600 and learner.num_target_updates >= 5
    assert all(np.isfinite(losses))
    assert after >= 0.8, f"exit head reached the exit in only {after:.0%} of greedy runs"


def make_learner(seed=0, capacity=4, optimizer="rmsprop", **kw):
    torch.manual_seed(seed)
    q_module = make_q_module(GridMLP((3, SIZE, SIZE), hidden=(32,)), num_actions=4, capacity=capacity)
    q_module.module.ensure_heads(2)
    loss = DDQNMMCLoss(q_module, gamma=GAMMA, beta=0.1)
    settings = dict(batch_size=8, update_every=4, learning_starts=100, target_update_every=50)
    settings.update(kw)
    return DQNLearner(loss, make_optimizer(loss.parameters(), optimizer, lr=1e-3), **settings)


def random_replay(n, seed=0):
    rng = np.random.default_rng(seed)
    env = OneRoom(goal=(4, 4), rng=rng)
    policy = make_policy(make_q_module(GridMLP((3, SIZE, SIZE)), 4), Categorical(4))
    replay = TensorDictReplayBuffer(storage=LazyTensorStorage(1000), sampler=RandomSampler())
    while len(replay) < n:
        replay.extend(to_transitions(run_episode(env, policy, 0, 1.0), option=int(rng.integers(0, 2))))
    return replay


def params_equal(a, b):
    return all(torch.equal(a[k].data, b[k].data) for k in a.keys(True, True))


def test_update_schedule_counts_frames():
    learner = make_learner()
    replay = random_replay(120)
    small = TensorDictReplayBuffer(storage=LazyTensorStorage(100))
    small.extend(replay.storage.get(torch.arange(60)))
    assert learner.step(small, 40) is None and learner.num_updates == 0  # replay below learning_starts
    assert learner.num_target_updates == 0
    stats = learner.step(replay, 10)  # 10 frames -> 2 updates, 2 frames carried over
    assert stats["updates"] == 2 and learner.num_updates == 2 and np.isfinite(stats["loss"])
    assert learner.num_target_updates == 1  # 50 frames seen
    loss = learner.loss_module
    assert params_equal(loss.value_network_params, loss.target_value_network_params)
    assert learner.step(replay, 2)["updates"] == 1
    assert learner.step(replay, 3) is None and learner.num_updates == 3
    assert not params_equal(loss.value_network_params, loss.target_value_network_params)
    learner.step(replay, 44)  # 99 frames: no copy yet
    assert learner.num_target_updates == 1
    learner.step(replay, 1)
    assert learner.num_target_updates == 2 and learner.frames == 100
    assert params_equal(loss.value_network_params, loss.target_value_network_params)


def test_non_finite_loss_raises_and_leaves_parameters():
    learner = make_learner(learning_starts=1)
    replay = random_replay(20)
    data = replay.storage[: len(replay)].clone()
    data["next", "option_reward"].fill_(float("nan"))
    replay = TensorDictReplayBuffer(storage=LazyTensorStorage(1000), sampler=RandomSampler())
    replay.extend(data.exclude("index"))
    before = learner.loss_module.value_network_params.clone()
    with pytest.raises(FloatingPointError, match="non-finite"):
        learner.step(replay, 4)
    assert params_equal(before, learner.loss_module.value_network_params)


def test_state_dict_roundtrip_resumes_identically():
    replay = random_replay(150)
    learner = make_learner()
    learner.step(replay, 130)
    learner.loss_module.value_network.module.ensure_heads(3)
    checkpoint = io.BytesIO()
    torch.save(learner.state_dict(), checkpoint)
    checkpoint.seek(0)
    state = torch.load(checkpoint)  # weights_only default: plain tensors and containers
    resumed = make_learner(seed=1)
    resumed.load_state_dict(state)
    assert resumed.loss_module.value_network.module.num_heads == 3
    assert (resumed.frames, resumed.num_updates, resumed.num_target_updates) == (130, 32, 1)
    assert params_equal(learner.loss_module.target_value_network_params,
                        resumed.loss_module.target_value_network_params)
    torch.manual_seed(7)
    a = learner.step(replay, 23)
    torch.manual_seed(7)
    b = resumed.step(replay, 23)
    assert a == b and a["updates"] == 6


@pytest.mark.parametrize("optimizer", ["rmsprop", "adam"])
def test_resume_into_a_larger_head_capacity(optimizer):
    replay = random_replay(150)
    learner = make_learner(optimizer=optimizer)
    learner.step(replay, 130)
    checkpoint = io.BytesIO()
    torch.save(learner.state_dict(), checkpoint)  # a real file's copy: no tensor shared with `learner`
    checkpoint.seek(0)
    state = torch.load(checkpoint)
    grown = make_learner(seed=1, capacity=8, optimizer=optimizer)
    fresh_rows = grown.loss_module.value_network.module.head_weight.detach()[4:].clone()
    grown.load_state_dict(state)
    net = grown.loss_module.value_network.module
    assert net.capacity == 8 and net.head_weight.shape[0] == 8 and net.num_heads == 2
    assert torch.equal(net.head_weight.detach()[:4], learner.loss_module.value_network.module.head_weight.detach())
    assert torch.equal(net.head_weight.detach()[4:], fresh_rows)  # added heads: this learner's init
    target = grown.loss_module.target_value_network_params
    assert target["module", "head_bias"].shape == (8, 4)
    for moments in grown.optimizer.state.values():
        for v in moments.values():
            if torch.is_tensor(v) and v.dim() and v.shape[0] == 8:
                assert not v[4:].any()  # added heads start with zero optimizer state
    torch.manual_seed(7)
    a = learner.step(replay, 23)
    torch.manual_seed(7)
    b = grown.step(replay, 23)
    assert a == b and a["updates"] == 6  # the added heads change nothing until they are used
    net.ensure_heads(6)  # the point of growing: heads the old capacity did not have
    with pytest.raises(ValueError, match=r"head_capacity can only grow on resume"):
        make_learner(capacity=2, optimizer=optimizer).load_state_dict(state)


def test_make_optimizer_defaults_and_errors():
    params = [torch.nn.Parameter(torch.zeros(2))]
    rms = make_optimizer(params)
    group = rms.param_groups[0]
    assert isinstance(rms, CenteredRMSprop) and group["lr"] == 2.5e-4
    assert (group["alpha"], group["eps"]) == (0.95, 0.01)
    adam = make_optimizer(params, "Adam", lr=1e-3, eps=1e-8)
    assert isinstance(adam, torch.optim.Adam) and adam.param_groups[0]["eps"] == 1e-8
    assert adam.defaults["fused"]  # float32 on CPU: the fused kernel
    as_double = make_optimizer([torch.nn.Parameter(torch.zeros(2, dtype=torch.float64))], "adam")
    assert not as_double.defaults["fused"]
    assert not make_optimizer(params, "adam", foreach=True).defaults.get("fused")
    with pytest.raises(ValueError, match="unknown optimizer 'sgd'"):
        make_optimizer(params, "sgd")


def test_centered_rmsprop_matches_the_dqn_update_by_hand():
    p = torch.nn.Parameter(torch.tensor([1.0, -2.0, 0.5]))
    opt = CenteredRMSprop([p], lr=0.1, alpha=0.9, eps=0.01)
    grads = [torch.tensor([0.5, -1.0, 0.0]), torch.tensor([0.25, 2.0, 0.0])]
    expected, n, m = p.detach().clone(), torch.zeros(3), torch.zeros(3)
    for g in grads:
        p.grad = g.clone()
        opt.step()
        n = 0.9 * n + 0.1 * g * g
        m = 0.9 * m + 0.1 * g
        expected = expected - 0.1 * g / torch.sqrt(n - m * m + 0.01)
    assert torch.allclose(p.detach(), expected, atol=1e-6)
    assert p[2].item() == 0.5  # a zero gradient (an undiscovered head) leaves the weight alone
