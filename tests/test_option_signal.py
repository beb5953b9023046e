"""option_signal on hand-made transitions, and OptionSignalTransform on a tiny TorchRL env."""
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase, TransformedEnv
from torchrl.envs.utils import check_env_specs

from daqn.abstraction import OptionSignalTransform, option_signal

F, T = torch.tensor([[False]]), torch.tensor([[True]])
S0, S1, S2 = torch.tensor([[0, 0]]), torch.tensor([[1, 0]]), torch.tensor([[0, 1]])
EXPLORE = torch.tensor([[-1, -1]])


def sig(start, goal, nxt, term=F, trunc=F, steps=0, cap=10, life=False):
    r, d, t = option_signal(start, goal, nxt, term, trunc, torch.tensor([steps]), cap, life)
    assert r.dtype == torch.float32 and d.dtype == torch.bool and t.dtype == torch.bool
    assert r.shape == d.shape == t.shape == (1, 1)
    return r.item(), d.item(), t.item()


def test_goal_reached():
    assert sig(S0, S1, S1) == (1.0, True, False)


def test_left_start_to_non_goal():
    assert sig(S0, S1, S2) == (0.0, True, False)


def test_still_in_start():
    assert sig(S0, S1, S0, steps=3) == (0.0, False, False)


def test_step_cap_truncates_not_terminal():
    assert sig(S0, S1, S0, steps=9, cap=10) == (0.0, False, True)
    assert sig(S0, S1, S0, steps=8, cap=10) == (0.0, False, False)
    # reaching the goal on the capped step is done, not truncated
    assert sig(S0, S1, S1, steps=9, cap=10) == (1.0, True, False)


def test_env_termination_and_truncation():
    assert sig(S0, S1, S0, term=T) == (0.0, True, False)
    assert sig(S0, S1, S0, trunc=T) == (0.0, False, True)


def test_life_loss_is_terminal():
    assert sig(S0, S1, S0, life=True) == (0.0, True, False)
    assert sig(S0, S1, S0, life=torch.tensor([True])) == (0.0, True, False)


def test_explore_option():
    assert sig(S0, EXPLORE, S0) == (0.0, False, False)
    assert sig(S0, EXPLORE, S1) == (0.0, True, False)


def test_batched_and_flat_flags():
    start = torch.tensor([[0, 0], [0, 0], [0, 0]])
    goal = torch.tensor([[1, 0], [1, 0], [-1, -1]])
    nxt = torch.tensor([[1, 0], [0, 0], [0, 1]])
    r, d, t = option_signal(start, goal, nxt, torch.zeros(3, dtype=torch.bool),
                            torch.tensor([False, True, False]), torch.tensor([0, 0, 0]), 5)
    assert r.squeeze(-1).tolist() == [1.0, 0.0, 0.0]
    assert d.squeeze(-1).tolist() == [True, False, True]
    assert t.squeeze(-1).tolist() == [False, True, False]


def test_bad_input():
    with pytest.raises(ValueError, match="same shape"):
        option_signal(S0, torch.tensor([[1, 0, 0]]), S0, F, F, torch.tensor([0]), 5)
    with pytest.raises(ValueError, match="step_cap"):
        option_signal(S0, S1, S0, F, F, torch.tensor([0]), 0)


class LineEnv(EnvBase):
    """A 1-D corridor of 4 cells; abstract = [cell // 2]; action 1 moves right; dies at the end."""

    def __init__(self):
        super().__init__(batch_size=())
        self.observation_spec = Composite(
            abstract=Bounded(0, 1, shape=(1,), dtype=torch.int64),
            lives=Unbounded((), dtype=torch.int64))
        self.action_spec = Categorical(2, shape=(), dtype=torch.int64)
        self.reward_spec = Unbounded((1,))
        self.done_spec = Composite(**{k: Categorical(2, shape=(1,), dtype=torch.bool)
                                      for k in ("done", "terminated", "truncated")})
        self.pos = 0

    def _reset(self, td):
        self.pos = 0
        return TensorDict(abstract=torch.tensor([0]), lives=torch.tensor(3), terminated=torch.tensor([False]),
                          done=torch.tensor([False]), truncated=torch.tensor([False]))

    def _step(self, td):
        self.pos = min(self.pos + int(td["action"]), 3)
        return TensorDict(abstract=torch.tensor([self.pos // 2]), lives=torch.tensor(3 - (self.pos == 3)),
                          reward=torch.zeros(1), terminated=torch.tensor([False]),
                          done=torch.tensor([False]), truncated=torch.tensor([False]))

    def _set_seed(self, seed):
        return seed


def test_transform_specs_and_explore_default():
    env = TransformedEnv(LineEnv(), OptionSignalTransform(step_cap=3))
    check_env_specs(env)
    td = env.rollout(4, break_when_any_done=False)
    assert td["next", "option_reward"].sum() == 0  # explore option never rewarded


def test_transform_reads_planner_keys_and_lives():
    env = TransformedEnv(LineEnv(), OptionSignalTransform(step_cap=3, lives_key="lives"))
    td = env.reset()
    td.update(dict(option_start=torch.tensor([0]), option_goal=torch.tensor([1]),
                   option_steps=torch.tensor(0), action=torch.tensor(1)))
    td = env.step(td)
    out = td["next"]  # pos 1: still in abstract 0
    assert (out["option_reward"].item(), out["option_done"].item(), out["option_truncated"].item()) == (0., False, False)
    td = env.step_mdp(td)
    td.update(dict(option_start=torch.tensor([0]), option_goal=torch.tensor([1]),
                   option_steps=torch.tensor(2), action=torch.tensor(1)))
    td = env.step(td)
    out = td["next"]  # pos 2: goal reached on the capped step
    assert (out["option_reward"].item(), out["option_done"].item(), out["option_truncated"].item()) == (1., True, False)
    td = env.step_mdp(td)
    td.update(dict(option_start=torch.tensor([1]), option_goal=torch.tensor([-1]),
                   option_steps=torch.tensor(0), action=torch.tensor(1)))
    out = env.step(td)["next"]  # pos 3: same abstract state but a life lost
    assert out["option_done"].item() and out["option_reward"].item() == 0


def test_transform_life_lost_key_absent_means_no_loss():
    env = TransformedEnv(LineEnv(), OptionSignalTransform(step_cap=100, life_lost_key="end-of-life"))
    td = env.reset()
    td.update(dict(action=torch.tensor(0)))
    assert not env.step(td)["next", "option_done"].item()


def test_numpy_and_torch_arrays_give_the_same_signal():
    """The transform computes on numpy views on CPU and on tensors elsewhere: one rule, both kinds."""
    import numpy as np

    from daqn.abstraction.option_signal import signal_arrays as _signal

    g = torch.Generator().manual_seed(0)
    start, nxt = torch.randint(0, 2, (64, 3), generator=g), torch.randint(0, 2, (64, 3), generator=g)
    goal = torch.randint(0, 2, (64, 3), generator=g)
    term, trunc = (torch.rand(64, 1, generator=g) < 0.2 for _ in range(2))
    lost = torch.rand(64, generator=g) < 0.2  # [B], as a lives comparison gives
    steps = torch.randint(0, 10, (64,), generator=g)
    torch_out = _signal(torch, start, goal, nxt, (term, lost), trunc, steps, 8)
    numpy_out = _signal(np, start.numpy(), goal.numpy(), nxt.numpy(), (term.numpy(), lost.numpy()),
                        trunc.numpy(), steps.numpy(), 8)
    for a, b in zip(torch_out, numpy_out):
        assert a.dtype == b.dtype and torch.equal(a, b)
    assert torch_out[0].sum() > 0 and torch_out[1].sum() > 0 and torch_out[2].sum() > 0  # every flag occurs
