"""DAQN on a stock TorchRL ``Collector`` (Four Rooms), instead of the agent's own PlannerCollector.

    python examples/stock_collector.py --frames 20000

The pieces (daqn/planner/module.py): ``PlannerPolicy`` starts the planner's options before the
agent's L0 policy acts, the env's ``OptionKeysTransform`` (installed by ``make_env``) carries the
running option from step to step, and ``OptionRecorder`` hands the planner the option runs that
end in each collected batch, in this process. The agent's replay and learner take the stock
batches as they are (``agent.observe``: the batch has the same keys as PlannerCollector's).
Difference from ``agent.make_collector``: the planner learns an option's outcome when its batch
arrives (up to ``frames_per_batch`` steps late), not at the step it ends.
"""
from __future__ import annotations

import argparse
import warnings

from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector

import daqn
from daqn.envs import make_env
from daqn.planner.module import OptionRecorder, PlannerPolicy


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=20_000)
    parser.add_argument("--frames-per-batch", type=int, default=100)
    parser.add_argument("--eval-every", type=int, default=5_000)
    parser.add_argument("--eval-frames", type=int, default=2_000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    env = make_env("four_rooms", seed=args.seed, step_cap=500)
    eval_env = make_env("four_rooms", seed=args.seed + 1, step_cap=500)
    agent = daqn.make_agent(env, env_name="four_rooms", seed=args.seed)
    # the planner first, then the agent's L0 policy (its head allocator and the multi-head DQN)
    policy = TensorDictSequential(PlannerPolicy(agent.planner), agent.policy)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)  # TorchRL 0.16's InitTracker default, announced
        collector = Collector(env, policy, frames_per_batch=args.frames_per_batch, total_frames=args.frames)
    recorder = OptionRecorder(agent.planner)
    frames, next_eval = 0, args.eval_every
    try:
        for batch in collector:
            frames += batch.numel()
            recorder(batch)        # the L1 learner: option runs that ended in this batch
            agent.observe(batch)   # the L0: option-tagged replay and DQN updates
            if frames >= next_eval or frames >= args.frames:
                reward = agent.evaluate(eval_env, frames=args.eval_frames)
                stats = agent.stats()
                print(f"frames {frames:>7}  eval_reward {reward:.3f}  option_runs {recorder.option_runs}  "
                      f"l1_states {stats['l1_states']}  l1_options {stats['l1_options']}", flush=True)
                next_eval += args.eval_every
    finally:
        collector.shutdown()
    print(f"done: {frames} frames on a stock Collector, {recorder.option_runs} option runs recorded")


if __name__ == "__main__":
    main()
