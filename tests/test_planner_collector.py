"""PlannerCollector on the hand-made TorchRL chain env (tests/chain_env.py)."""
import os
import pickle
import sys

import pytest
import torch

from daqn.planner import RMaxPlanner
from daqn.planner.collector import PlannerCollector

sys.path.insert(0, os.path.dirname(__file__))  # tests/chain_env.py, however pytest imports us
from chain_env import ChainEnv, ScriptedPolicy, reachable_states  # noqa: E402


def make(batch=(), step_cap=20, collector_cap=500, fpb=40, total=200, seed=0, **kw):
    env = ChainEnv(batch_size=batch, max_steps=60, step_cap=step_cap)
    planner = RMaxPlanner(4, 2, m=3, n_explore=8, gamma=0.95, seed=seed, **kw)
    policy = ScriptedPolicy(seed, use_epsilon=False)
    return PlannerCollector(env, policy, planner, frames_per_batch=fpb, total_frames=total,
                            step_cap=collector_cap), planner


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
    batches = list(collector)
    assert len(batches) == 5 and collector.frames == 200
    b = batches[0]
    assert b.batch_size == torch.Size([40])
    assert b["option"].dtype == torch.int64 and b["option"].shape == (40,)
    assert b["option_start"].shape == (40, 4) and b["option_goal"].dtype == torch.int64
    assert b["option_steps"].dtype == torch.int64
    assert b["epsilon"].dtype == torch.float32 and b["option_eval"].dtype == torch.bool
    assert ("next", "option_done") in b.keys(include_nested=True) and "action" in b.keys()
    for batch in batches:
        check_option_bookkeeping(batch)
    explore = batch["option"] == 0
    assert torch.all(batch["option_goal"][explore] == -1) and torch.all(batch["epsilon"][explore] == 1.0)
    assert planner.option_runs == collector.option_runs > 0
    assert planner.stats()["l1_states"] >= 2
    collector.update_policy_weights_()
    collector.shutdown()


def test_batched_env_shape_and_learning_reaches_goal():
    collector, planner = make(batch=(3,), fpb=60, total=1200)
    rewards = []
    for batch in collector:
        assert batch.batch_size == torch.Size([3, 20])
        check_option_bookkeeping(batch)
        rewards += collector.drain_episode_rewards()
    assert collector.episode_rewards == []  # drained
    assert collector.episodes == len(rewards) > 0
    assert set(planner.model.state_attrs) == reachable_states()
    assert max(rewards) == 1.0  # went back for the key, unlocked the door, reached the goal
    heads = batch["option"][batch["option"] > 0]
    assert torch.all(heads <= planner.model.num_options)


def test_collector_step_cap_ends_options():
    collector, planner = make(step_cap=1000, collector_cap=3, fpb=60, total=60)
    batch = next(iter(collector))
    assert int(batch["option_steps"].max()) <= 2
    assert collector.option_runs >= 60 // 3 - 1


def test_evaluation_collector_uses_known_options():
    collector, planner = make(batch=(2,), fpb=40, total=1200)
    for _ in collector:
        pass
    ev = PlannerCollector(ChainEnv(batch_size=(2,), max_steps=60), ScriptedPolicy(1, use_epsilon=False),
                          planner, frames_per_batch=40, total_frames=40, evaluate=True)
    batch = next(iter(ev))
    ran = batch["option"] > 0
    assert ran.any()
    assert torch.all(batch["option_eval"][ran]) and torch.allclose(
        batch["epsilon"][ran], torch.tensor(planner.min_epsilon))
    for head in batch["option"][ran].unique().tolist():
        assert planner.model.tries[head - 1] >= planner.vi.m


def test_state_dict_roundtrip_and_bad_input():
    collector, planner = make(fpb=40, total=80)
    for _ in collector:
        pass
    sd = pickle.loads(pickle.dumps(collector.state_dict()))
    other, _ = make(fpb=40, total=80)
    other.load_state_dict(sd)
    assert other.frames == 80 and other.planner.stats()["l1_states"] == planner.stats()["l1_states"]
    with pytest.raises(ValueError, match="frames_per_batch"):
        PlannerCollector(ChainEnv(batch_size=(4,)), ScriptedPolicy(), planner, frames_per_batch=2)
    with pytest.raises(ValueError, match="total_frames"):
        PlannerCollector(ChainEnv(), ScriptedPolicy(), planner, frames_per_batch=2, total_frames=-5)
    assert list(PlannerCollector(ChainEnv(), ScriptedPolicy(), planner, frames_per_batch=2, total_frames=0)) == []


class StartRecordingPlanner(RMaxPlanner):
    """The real planner, also remembering which choices the collector marked as episode starts."""

    def choose(self, abstract, predicates, evaluate=None, episode_start=False):
        self.starts = getattr(self, "starts", []) + [bool(episode_start)]
        return super().choose(abstract, predicates, evaluate, episode_start)


def test_episode_starts_are_marked_for_the_planner():
    env = ChainEnv(max_steps=60, step_cap=20)
    planner = StartRecordingPlanner(4, 2, m=3, n_explore=8, gamma=0.95, seed=0)
    collector = PlannerCollector(env, ScriptedPolicy(0, use_epsilon=False), planner, frames_per_batch=40,
                                 total_frames=400, step_cap=500)
    for _ in collector:
        pass
    assert planner.starts[0] and sum(planner.starts) == collector.episodes + 1  # the first reset too
    assert not all(planner.starts)
