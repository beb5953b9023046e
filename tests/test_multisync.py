"""DAQN under TorchRL's MultiSyncCollector: workers choose with planner copies, the main process learns L1."""
import functools
import os
import sys
import warnings

import torch
from torchrl.collectors import MultiSyncCollector

import daqn
from daqn.envs.factory import make_env
from daqn.planner.module import OptionRecorder
from daqn.planner.sync import PlannerSync

sys.path.insert(0, os.path.dirname(__file__))
from test_stock_collector import CAP, RoomBands, option_ends  # noqa: E402


def make_worker_env(seed):
    return make_env("four_rooms", seed=seed, step_cap=CAP, abstraction=RoomBands)


def test_multisync_workers_choose_what_the_main_planner_learnt():
    torch.manual_seed(0)
    # the agent is built on an env of the batch shape the collector yields ([2] workers): the
    # replay keeps one stream per worker
    env = make_env("four_rooms", num_envs=2, seed=0, step_cap=CAP, abstraction=RoomBands)
    agent = daqn.make_agent(env, env_name="four_rooms", seed=0, **{"learner.learning_starts": 200})
    env.close()
    sync = PlannerSync()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # TorchRL's deprecation notes on its weight updaters
        collector = MultiSyncCollector([functools.partial(make_worker_env, s) for s in (1, 2)],
                                       agent.worker_policy(sync), frames_per_batch=200, total_frames=1000)
    recorder = OptionRecorder(agent.planner, episode_ends_only=False)
    ends, discovered_ran, losses = 0, [], []
    try:
        for batch in collector:
            assert batch.batch_size == (2, 100)
            ends += int(option_ends(batch).sum())
            recorder(batch)
            losses += agent.observe(batch)  # heads, replay, L0 updates in the main process
            sync.publish(agent.planner)
            collector.update_policy_weights_()
            discovered_ran.append(int((batch["option_id"] >= 0).sum()))
    finally:
        collector.shutdown()
        sync.close()
    # one L1 learner: every run that ended in the workers was recorded once, here
    assert agent.planner.option_runs == recorder.option_runs == ends > 0
    assert agent.stats()["l1_options"] >= 2 and sync.published >= 2
    # the first batch's planner copies knew nothing; later ones ran the options the main process learnt
    assert discovered_ran[0] == 0 and sum(discovered_ran[1:]) > 0
    assert losses and not sync.directory.exists()


def test_planner_sync_publishes_changes_and_keeps_the_copys_generator():
    import pickle

    import numpy as np

    from daqn.planner import RMaxPlanner
    from daqn.planner.planner import EXPLORE

    learner = RMaxPlanner(2, 1, m=1, n_explore=2, seed=0)
    sync = PlannerSync()
    copy = pickle.loads(pickle.dumps(sync))  # what a worker holds
    worker = RMaxPlanner(2, 1, m=1, n_explore=2, seed=5)
    assert not copy.refresh(worker)  # nothing published yet
    assert sync.publish(learner) and not sync.publish(learner)  # unchanged: not written again
    choice = learner.choose(np.array([0, 0]), np.array([False]))
    assert choice.option == EXPLORE
    learner.record(choice, 0.0, np.array([1, 0]), np.array([True]), False)
    assert sync.publish(learner)
    rng_before = worker.rng.bit_generator.state
    assert copy.refresh(worker) and not copy.refresh(worker)
    assert worker.model.state_attrs == learner.model.state_attrs and worker.option_runs == learner.option_runs == 1
    assert worker.rng.bit_generator.state == rng_before  # its own tie-breaks
    copy.close()  # a copy never removes the learner's directory
    assert sync.path.exists()
    sync.close()
    assert not sync.directory.exists()
