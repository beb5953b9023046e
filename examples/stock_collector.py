"""DAQN in a plain TorchRL training loop (Four Rooms): a stock ``Collector``, the agent's replay
buffer and loss, your own optimizer and target-network updater.

    python examples/stock_collector.py --frames 30000

The pieces: ``agent.policy`` (the planner's ``PlannerPolicy``, which closes and starts options,
then the multi-head Q-network with its per-option epsilon) runs under
``torchrl.collectors.Collector``; the env's ``OptionKeysTransform`` (installed by ``make_env``)
carries the running option from step to step and caps its length; the planner policy hands the
planner each option run at the step after it ended, ``agent.recorder`` those that ended with
their episode; ``agent.replay`` is a ``torchrl.data.TensorDictReplayBuffer`` whose ``extend`` stores option runs with their Monte-Carlo returns, and ``agent.loss`` is a
``torchrl.objectives.LossModule`` (Double DQN mixed with Monte-Carlo returns, one head per option).
``daqn-train`` runs the same pieces (``agent.make_collector`` is this Collector with the recorder
as its ``postproc``) with its own learner, logging and checkpoints.
"""
from __future__ import annotations

import argparse
import warnings

import torch
from torchrl.collectors import Collector
from torchrl.objectives import HardUpdate

import daqn
from daqn.envs import make_env


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=30_000)
    parser.add_argument("--frames-per-batch", type=int, default=100)
    parser.add_argument("--eval-every", type=int, default=5_000)
    parser.add_argument("--eval-frames", type=int, default=2_000)
    parser.add_argument("--learning-starts", type=int, default=2_000)
    parser.add_argument("--lr", type=float, default=1e-3)  # the recipe's Adam step on the grid worlds
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    torch.manual_seed(args.seed)

    env = make_env("four_rooms", seed=args.seed, step_cap=500)
    eval_env = make_env("four_rooms", seed=args.seed + 1, step_cap=500)
    agent = daqn.make_agent(env, env_name="four_rooms", seed=args.seed)
    optimizer = torch.optim.Adam(agent.loss.parameters(), lr=args.lr, eps=1e-4)  # the recipe's Adam
    target = HardUpdate(agent.loss, value_network_update_interval=100)  # gradient steps: every 400 frames
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)  # TorchRL 0.16's InitTracker default, announced
        collector = Collector(env, agent.policy, frames_per_batch=args.frames_per_batch, total_frames=args.frames)
    frames, next_eval = 0, args.eval_every
    try:
        for batch in collector:
            frames += batch.numel()
            agent.recorder(batch)       # L1: the option runs that ended with an episode
            agent.replay.extend(batch)  # L0 replay: finished option runs, with their returns
            if len(agent.replay) >= args.learning_starts:
                for _ in range(batch.numel() // 4):  # one update every 4 frames, as the paper
                    loss = agent.loss(agent.replay.sample(32))["loss"]
                    optimizer.zero_grad()
                    loss.backward()
                    torch.nn.utils.clip_grad_norm_(agent.loss.parameters(), 10.0)
                    optimizer.step()
                    target.step()
            if frames >= next_eval or frames >= args.frames:
                reward = agent.evaluate(eval_env, frames=args.eval_frames)
                stats = agent.stats()
                print(f"frames {frames:>7}  eval_reward {reward:.3f}  option_runs {agent.recorder.option_runs}  "
                      f"l1_states {stats['l1_states']}  l1_options {stats['l1_options']}", flush=True)
                next_eval += args.eval_every
    finally:
        collector.shutdown()
    print(f"done: {frames} frames on a stock Collector, {agent.recorder.option_runs} option runs recorded")


if __name__ == "__main__":
    main()
