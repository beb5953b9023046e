"""PlannerCollector (a stock TorchRL Collector with the planner) on the chain env (tests/chain_env.py)."""
import os
import sys

import pytest
import torch
from torchrl.collectors import Collector
from torchrl.envs import TransformedEnv

from daqn.abstraction.option_keys import OptionKeysTransform
from daqn.agents.common import finished_returns
from daqn.planner import RMaxPlanner
from daqn.planner.collector import PlannerCollector

sys.path.insert(0, os.path.dirname(__file__))  # tests/chain_env.py, however pytest imports us
from chain_env import ChainEnv, ScriptedPolicy, reachable_states  # noqa: E402


def chain(batch=(), max_steps=60, step_cap=20):
    """The chain env with the planner's option keys declared and carried, as make_env builds envs."""
    return TransformedEnv(ChainEnv(batch_size=batch, max_steps=max_steps, step_cap=step_cap), OptionKeysTransform(4, 2))


def make(batch=(), step_cap=20, fpb=40, total=200, seed=0, **kw):
    planner = RMaxPlanner(4, 2, m=3, n_explore=8, gamma=0.95, seed=seed, **kw)
    policy = ScriptedPolicy(seed, use_epsilon=False)
    return PlannerCollector(chain(batch, step_cap=step_cap), policy, planner, frames_per_batch=fpb,
                            total_frames=total), planner


def check_option_bookkeeping(batch):
    """Along time: option_steps counts up inside an option and restarts at 0 after it ends;
    a new option starts where the agent is."""
    steps, start, abstract = batch["option_steps"], batch["option_start"], batch["abstract"]
    ended = (batch["next", "option_done"] | batch["next", "option_truncated"] | batch["next", "done"])[..., 0]
    for t in range(1, steps.shape[-1]):
        prev_end = ended[..., t - 1]
        assert torch.equal(steps[..., t], torch.where(prev_end, 0, steps[..., t - 1] + 1))
    fresh = steps == 0
    assert torch.equal(start[fresh], abstract[fresh])


def test_single_env_batches_keys_and_total_frames():
    collector, planner = make(fpb=40, total=200)
    assert isinstance(collector, Collector)
    batches = [b.clone() for b in collector]
    assert len(batches) == 5 and sum(b.numel() for b in batches) == 200
    b = batches[0]
    assert b.batch_size == torch.Size([40])
    assert b["head"].dtype == torch.int64 and b["head"].shape == (40,)
    assert b["option_start"].shape == (40, 4) and b["option_goal"].dtype == torch.int64
    assert b["option_steps"].dtype == torch.int64
    assert b["epsilon"].dtype == torch.float32 and b["option_eval"].dtype == torch.bool
    assert ("next", "option_done") in b.keys(include_nested=True) and "action" in b.keys()
    for batch in batches:
        check_option_bookkeeping(batch)
    explore = batch["head"] == 0
    assert torch.all(batch["option_goal"][explore] == -1) and torch.all(batch["epsilon"][explore] == 1.0)
    assert planner.option_runs == collector.option_runs > 0
    assert planner.stats()["l1_states"] >= 2
    collector.update_policy_weights_()
    collector.shutdown()


def test_batched_env_shape_and_learning_reaches_goal():
    collector, planner = make(batch=(3,), fpb=60, total=1200)
    rewards, running = [], torch.zeros(3, dtype=torch.float64)
    for batch in collector:
        assert batch.batch_size == torch.Size([3, 20])
        check_option_bookkeeping(batch)
        rewards += finished_returns(batch, running)
    assert collector.episodes == len(rewards) > 0
    assert set(planner.model.state_attrs) == reachable_states()
    assert max(rewards) == 1.0  # went back for the key, unlocked the door, reached the goal
    heads = batch["head"][batch["head"] > 0]
    assert torch.all(heads <= planner.model.num_options)


def test_the_env_step_cap_ends_options_in_the_collector():
    collector, planner = make(step_cap=3, fpb=60, total=60)
    batch = next(iter(collector))
    assert int(batch["option_steps"].max()) <= 2
    assert collector.option_runs >= 60 // 3 - 1


def test_evaluation_collector_uses_known_options():
    collector, planner = make(batch=(2,), fpb=40, total=1200)
    for _ in collector:
        pass
    ev = PlannerCollector(chain((2,)), ScriptedPolicy(1, use_epsilon=False),
                          planner, frames_per_batch=40, total_frames=40, evaluate=True)
    batch = next(iter(ev))
    ran = batch["head"] > 0
    assert ran.any()
    assert torch.all(batch["option_eval"][ran]) and torch.allclose(
        batch["epsilon"][ran], torch.tensor(planner.min_epsilon))
    for head in batch["head"][ran].unique().tolist():
        assert planner.model.tries[head - 1] >= planner.vi.m


def test_bad_total_frames_and_an_empty_run():
    planner = RMaxPlanner(4, 2, seed=0)
    with pytest.raises(ValueError, match="total_frames"):
        PlannerCollector(chain(), ScriptedPolicy(), planner, frames_per_batch=2, total_frames=-5)
    assert [b for b in PlannerCollector(chain(), ScriptedPolicy(), planner, frames_per_batch=2, total_frames=0)] == []
    assert planner.option_runs == 0


class StartRecordingPlanner(RMaxPlanner):
    """The real planner, also remembering which choices the collector marked as episode starts."""

    def choose(self, abstract, predicates, evaluate=None, episode_start=False):
        self.starts = getattr(self, "starts", []) + [bool(episode_start)]
        return super().choose(abstract, predicates, evaluate, episode_start)


def test_episode_starts_are_marked_for_the_planner():
    planner = StartRecordingPlanner(4, 2, m=3, n_explore=8, gamma=0.95, seed=0)
    collector = PlannerCollector(chain(), ScriptedPolicy(0, use_epsilon=False), planner, frames_per_batch=40,
                                 total_frames=400)
    for _ in collector:
        pass
    assert planner.starts[0] and sum(planner.starts) == collector.episodes + 1  # the first reset too
    assert not all(planner.starts)
