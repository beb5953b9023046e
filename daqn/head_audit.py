"""Audit of a grid-world run's L0 heads: each known option tried from every cell of its states.

Why: an option's success rate (what sets its epsilon and what the planner trusts) comes from the
evaluation runs it happened to get, from the cells where those runs started. Rolling the greedy
head out from every floor cell of every state where the option applies shows where a head has
not learnt (results.md, Toy MR: heads that walk into a wall where their runs rarely start).

``python -m daqn.head_audit RUN_DIR`` (or a ``checkpoint.pt``) prints one JSON object:
``mean_success`` over the audited options and, per option, the share of start cells from
which the head (greedy, or at ``--epsilon``) reached the goal, the mean steps it took, how
the other rollouts ended (``other`` abstract state, ``died``, ``timeout``) and its three weakest
start states. Grid worlds only: it sets true states with ``set_state``.
"""
from __future__ import annotations

import argparse
import json
from collections import Counter

import numpy as np
import torch

from daqn.envs.gridworld.maps import DOOR, KEY, TRAP
from daqn.envs.repeat_guard import RunMemory
from daqn.planner.oracle import gym_envs_of
from daqn.planner.planner import head_of


def start_cells(grid_env, projection, abstract) -> list:
    """True states (``GridState``) of every floor cell whose projection is ``abstract``."""
    abstract = tuple(int(v) for v in abstract)
    room = abstract[0]
    label = abstract[1] if projection.use_sectors else 0
    held, collected, opened = projection.inventory(abstract)
    cells = grid_env.grid_map.rooms[room].cells
    out = []
    for x, y in sorted(grid_env.sector_cells(room, label)):
        if cells[y, x] in (KEY, DOOR, TRAP):
            continue  # the agent never stands on these
        state = grid_env.start_state()._replace(room=room, x=x, y=y, keys_held=held, collected=collected,
                                                opened=opened, entry_x=x, entry_y=y)
        grid_env.set_state(state)
        if tuple(int(v) for v in projection.abstract_of(grid_env.current_info())) == abstract:
            out.append(state)
    return out


def rollout(grid_env, projection, qnet, head: int, state, goal: tuple, max_steps: int,
            epsilon: float = 0.0, rng: np.random.Generator | None = None,
            no_repeat: bool = False) -> tuple[str, int]:
    """Run of ``head`` from ``state`` (a random action with probability ``epsilon``, else greedy;
    ``no_repeat``: greedy over the actions taken least often from this cell in the run, as
    ``agent.acting=no_repeat`` acts).

    Returns how it ended ('goal', 'other', 'died' or 'timeout') and the steps it took.
    """
    rng = np.random.default_rng() if rng is None else rng
    grid_env.set_state(state)
    start = tuple(int(v) for v in projection.abstract_of(grid_env.current_info()))
    option = torch.tensor([head])
    memory = None
    for step in range(1, max_steps + 1):
        obs = torch.from_numpy(grid_env.current_observation()).unsqueeze(0)
        with torch.no_grad():
            q = qnet(obs, option)
        if no_repeat:
            memory = memory or RunMemory(q.shape[-1])
            if (allowed := memory.allowed(obs)) is not None:
                q = torch.where(torch.tensor(allowed), q, torch.finfo(q.dtype).min)
        action = int(rng.integers(q.shape[-1])) if epsilon and rng.random() < epsilon else int(q.argmax(-1))
        if memory is not None:
            memory.record(obs, action)
        _, _, terminated, _, info = grid_env.step(action)
        now = tuple(int(v) for v in projection.abstract_of(info))
        if now == goal:
            return "goal", step
        if terminated:
            return "died", step
        if now != start:
            return "other", step
    return "timeout", max_steps


def audit_heads(agent, env, min_tries: int = 100, max_steps: int = 100, epsilon: float = 0.0,
                seed: int = 0) -> dict:
    """Success of every option with at least ``min_tries`` tries, from every start cell.

    ``epsilon=0`` is the strict greedy audit; the evaluation runs that set success rates act at
    the planner's ``min_epsilon`` for up to the 500-step option budget, which frees a head that
    greedily bumps into a wall for ever (``--epsilon 0.01 --max-steps 500`` audits that way). A
    run's heads act as its agent does: under ``agent.acting=no_repeat`` from a cell the least
    tried actions first.
    """
    rng = np.random.default_rng(seed)
    no_repeat = agent.skills.acting is not None and agent.skills.acting.mask_key is not None
    grid_env = gym_envs_of(env)[0]
    projection = env.projection
    model = agent.planner.model
    qnet = agent.qnet
    was_training = qnet.training
    qnet.eval()
    cells_of: dict[int, list] = {}
    per_option = []
    try:
        for o in range(model.num_options):
            if model.tries[o] < min_tries or head_of(o) >= qnet.num_heads:
                continue
            outcomes, goal_steps, by_state = Counter(), [], []
            for s in (model.pair_state[p] for p in model.option_pairs[o]):  # the states it applies in
                if s not in cells_of:
                    cells_of[s] = start_cells(grid_env, projection, model.state_attrs[s])
                goal = model.goal_of(s, o)
                reached = 0
                for state in cells_of[s]:
                    end, steps = rollout(grid_env, projection, qnet, head_of(o), state, goal, max_steps, epsilon, rng,
                                         no_repeat)
                    outcomes[end] += 1
                    if end == "goal":
                        goal_steps.append(steps)
                        reached += 1
                if cells_of[s]:
                    by_state.append({"state": s, "attrs": [int(v) for v in model.state_attrs[s]],
                                     "cells": len(cells_of[s]), "success": reached / len(cells_of[s])})
            n = sum(outcomes.values())
            per_option.append({
                "option": o, "diff": [list(t) for t in model.option_diff[o]], "tries": int(model.tries[o]),
                "success_rate": model.success_rate(o), "cells": n,
                "success": outcomes["goal"] / n if n else None, "outcomes": dict(outcomes),
                "goal_steps_mean": float(np.mean(goal_steps)) if goal_steps else None,
                # a head can fail from one start state only (one inventory), hidden in the mean
                "weakest_states": sorted(by_state, key=lambda b: b["success"])[:3],
            })
    finally:
        qnet.train(was_training)
    rated = [p["success"] for p in per_option if p["success"] is not None]
    return {"epsilon": epsilon, "max_steps": max_steps, "no_repeat": no_repeat, "options_audited": len(per_option),
            "mean_success": float(np.mean(rated)) if rated else None,
            "options": sorted(per_option, key=lambda p: (p["success"] is None, p["success"]))}


def main(argv=None) -> dict:
    from daqn.evaluate import add_acting_argument

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("path", help="a run directory or its checkpoint.pt")
    parser.add_argument("--min-tries", type=int, default=100, help="audit options tried at least this often")
    parser.add_argument("--max-steps", type=int, default=100, help="steps per rollout")
    parser.add_argument("--epsilon", type=float, default=0.0,
                        help="random-action probability (0 = greedy; evaluation runs use the planner's min_epsilon)")
    parser.add_argument("--max-listed", type=int, default=20, help="options listed at most (weakest first)")
    add_acting_argument(parser)
    args = parser.parse_args(argv)
    if not 0.0 <= args.epsilon <= 1.0 or args.max_steps < 1:
        parser.error(f"need 0 <= --epsilon <= 1 and --max-steps >= 1 (got {args.epsilon}, {args.max_steps})")
    from hydra.utils import instantiate

    from daqn.checkpoint import load_run_or_exit
    from daqn.config import saved_run_config
    from daqn.evaluate import agent_from_checkpoint

    path, ckpt = load_run_or_exit(parser, args.path)
    cfg = saved_run_config(ckpt.get("config", {}))
    if cfg.get("agent", {}).get("l0") != "dqn" or "learner" not in ckpt.get("agent", {}):
        parser.error(f"{path} is not a learned-L0 DAQN run (agent.l0=dqn)")
    env = instantiate(cfg.env, seed=0, _recursive_=False)
    try:
        report = audit_heads(agent_from_checkpoint(ckpt, cfg, env, acting=args.acting), env, args.min_tries, args.max_steps,
                             args.epsilon)
    finally:
        env.close()
    report = {"checkpoint": str(path), "frames": ckpt.get("frames"), **report}
    report["options"] = report["options"][: args.max_listed]
    print(json.dumps(report))
    return report


if __name__ == "__main__":
    main()
