"""DAQN on a stock TorchRL Collector: the env's option keys, PlannerPolicy and the batch-side recorder."""
import os
import warnings

import numpy as np
import pytest
import torch
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import Unbounded
from torchrl.envs.utils import check_env_specs

from daqn.abstraction import AbstractionSpec, Attribute, Projection
from daqn.abstraction.option_keys import NO_OPTION, OPTION_KEYS, OptionKeysTransform
from daqn.agents.common import action_spec, make_trunk, observation_shape
from daqn.agents.skills import HeadAllocator
from daqn.agents.policy import make_policy
from daqn.agents.qnet import make_q_module
from daqn.envs.factory import make_env
from daqn.planner import EXPLORE, RMaxPlanner
from daqn.planner.module import OptionRecorder, PlannerPolicy

CAP = 20


class RoomBands(Projection):
    """Room and row band (3 rows each) of the agent: a random walk changes abstract state within a
    few steps, where the room-level abstraction needs a long maze path (a test needs options)."""

    def __init__(self, env=None):
        self.spec = AbstractionSpec([Attribute("room", 4), Attribute("band", 4)], ["upper"])
        self.info_keys = {"room": Unbounded((), dtype=torch.int64), "cell": Unbounded((2,), dtype=torch.int64)}

    def project(self, info):
        band = int(np.asarray(info["cell"]).reshape(-1)[1]) // 3
        return np.array([int(np.asarray(info["room"])), band], np.int64), np.array([band < 2])


def l0_and_planner(env, seed=0, capacity=64):
    """The real L0 policy (as DAQNAgent builds it) and a small planner."""
    torch.manual_seed(seed)
    spec = env.abstraction
    planner = RMaxPlanner(spec.num_attributes, spec.num_predicates, m=3, n_explore=3, head_capacity=capacity,
                          seed=seed)
    q = make_q_module(make_trunk(observation_shape(env), 32), int(action_spec(env).space.n), capacity=capacity)
    l0 = make_policy(q, action_spec(env), generator=torch.Generator().manual_seed(seed))
    return planner, q.module, l0


def option_ends(batch):
    nxt = batch["next"]
    return (nxt["option_done"] | nxt["option_truncated"] | nxt["done"]).squeeze(-1)


def test_env_declares_the_option_keys_and_keeps_the_no_planner_semantics():
    env = make_env("four_rooms", seed=0, step_cap=3)
    check_env_specs(env)
    assert any(isinstance(t, OptionKeysTransform) for t in env.transform)
    for key in OPTION_KEYS:  # state keys (ParallelEnv ships them to workers) and observations (step_mdp)
        assert key in env.full_state_spec.keys() and key in env.full_observation_spec.keys()
    td = env.reset()
    assert int(td["option_id"]) == NO_OPTION and int(td["option_steps"]) == 0
    assert torch.equal(td["option_start"], td["abstract"]) and torch.all(td["option_goal"] == -1)
    # no planner: every step is a fresh explore option from the current state, as before
    r = env.rollout(8)
    assert not r["next", "option_truncated"].any() and not r["next", "option_steps"].any()
    assert torch.equal(r["option_start"], r["abstract"])
    # a planner option (option_id >= -1) is counted: the cap of OptionSignalTransform ends it
    td = env.reset().set("option_id", torch.tensor(EXPLORE)).set("action", torch.tensor(0))
    steps = []
    for _ in range(3):
        td = env.step(td)
        steps.append((int(td["next", "option_steps"]), bool(td["next", "option_truncated"])))
        td = env.step_mdp(td).set("action", torch.tensor(0))
    assert steps == [(1, False), (2, False), (3, True)]


def collect_with_stock_collector(env, frames, fpb, record_inline=True, **kwargs):
    planner, qnet, l0 = l0_and_planner(env)
    planner_policy = PlannerPolicy(planner, record=record_inline)
    policy = TensorDictSequential(planner_policy, HeadAllocator(planner, qnet), l0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)  # TorchRL 0.16's InitTracker default, announced
        collector = Collector(env, policy, frames_per_batch=fpb, total_frames=frames, **kwargs)
    recorder = OptionRecorder(planner, episode_ends_only=record_inline, runs=planner_policy.runs)
    batches, at_episode_ends = [], 0
    for batch in collector:
        at_episode_ends += len(recorder(batch))
        batches.append(batch.clone())
    collector.shutdown()
    return planner, recorder, batches, at_episode_ends


def test_stock_collector_runs_the_planner_and_caps_options():
    env = make_env("four_rooms", seed=0, step_cap=CAP, abstraction=RoomBands)
    planner, recorder, batches, at_episode_ends = collect_with_stock_collector(env, frames=600, fpb=100)
    ends = sum(int(option_ends(b).sum()) for b in batches)
    # the policy records a run at the step after it ended (the last step's run is still open), the
    # recorder those that ended with their episode
    last = batches[-1][-1]
    open_run = int(bool(option_ends(last)) and not bool(last["next", "done"]))
    assert recorder.option_runs == planner.option_runs == ends - open_run > 0
    assert at_episode_ends == sum(int(b["next", "done"].sum()) for b in batches)
    stats = planner.stats()
    assert stats["l1_states"] >= 3 and stats["l1_options"] >= 2  # the L1 model learnt from the batches
    batch = torch.cat(batches, 0)  # [T] in time order
    steps, ended = batch["option_steps"], option_ends(batch)
    assert torch.equal(batch["next", "option_steps"], steps + 1)
    assert torch.equal(steps[1:], torch.where(ended[:-1], 0, steps[:-1] + 1)) and int(steps[0]) == 0
    assert int(batch["next", "option_steps"].max()) <= CAP  # no option runs longer than the cap
    capped = batch["next", "option_truncated"].squeeze(-1) & ~batch["next", "truncated"].squeeze(-1)
    assert capped.any() and torch.all(batch["next", "option_steps"][capped] == CAP)
    assert (batch["option_id"] != NO_OPTION).all() and (batch["option_id"] >= 0).any()  # discovered ones ran
    discovered = batch["option_id"] >= 0
    assert torch.equal(batch["head"][discovered], batch["option_id"][discovered] + 1)
    # option_return sums the env reward over the option, this step included
    reward = batch["next", "reward"].squeeze(-1).double()
    expected, acc = [], 0.0
    for t in range(batch.shape[0]):
        acc = (0.0 if t == 0 or ended[t - 1] else acc) + float(reward[t])
        expected.append(acc)
    assert torch.allclose(batch["next", "option_return"], torch.tensor(expected, dtype=torch.float64))
    check_env_specs(env)


def test_stock_collector_on_a_batched_env_with_init_tracker():
    env = make_env("four_rooms", num_envs=2, seed=0, step_cap=CAP, abstraction=RoomBands)
    planner, recorder, batches, recorded = collect_with_stock_collector(  # the recorder records every run
        env, frames=200, fpb=100, record_inline=False, auto_register_policy_transforms=True)  # + InitTracker
    assert batches[0].batch_size == (2, 50) and "is_init" in batches[0].keys()
    assert recorded == planner.option_runs == sum(int(option_ends(b).sum()) for b in batches) > 0
    assert planner.stats()["l1_states"] >= 2
    assert int(max(b["next", "option_steps"].max() for b in batches)) <= CAP
    check_env_specs(env)
    env.close()


@pytest.mark.skipif(not os.environ.get("DAQN_TEST_PARALLEL"),
                    reason="ParallelEnv start-up takes ~15 s on this machine; set DAQN_TEST_PARALLEL=1")
def test_parallel_env_workers_receive_the_option_keys():
    """Declared state keys reach ParallelEnv workers (undeclared root keys did not)."""
    env = make_env("four_rooms", num_envs=2, parallel=True, seed=0, step_cap=2)
    td = env.reset()
    td.update({"option_steps": torch.tensor([1, 0]), "action": torch.tensor([0, 0])})
    assert env.step(td)["next", "option_truncated"].flatten().tolist() == [True, False]
    env.close()
