"""The L1 planner alone on Toy MR: frames until every room is found, with perfect L0 skills.

``agent.l0=oracle`` through daqn-train measures how fast the planner explores once skills are
not the limit, but it runs TorchRL's loop, replay and logging around every step (300-800
frames/s here). This drives the same pieces, the preset's :class:`~daqn.planner.RMaxPlanner`
and :class:`~daqn.planner.oracle.OracleL0`, on the gymnasium grid env directly (3,000-7,000
frames/s on one core), so a change to L1 exploration can be weighed on several seeds in
minutes. Option runs end as daqn-train ends them (the abstract state changes, the episode ends,
or 500 steps); explore runs act uniformly at random, options play the oracle's plan.

On the original map, seeds 0-4: all 24 rooms at 1.129M / 1.158M / 0.918M / 1.138M / 0.795M with
the preset of 2026-12-22 (predicted states, per-state outcomes; ``planner.option_diffs=absolute``
since 2026-12-25); the planner before needed 1.855M / 2.047M / 1.988M / 1.219M / 1.958M here,
and 1.90M / 2.05M on seeds 0 / 1 through daqn-train with ``agent.l0=oracle`` (the RNG streams differ).

Run (the original maps from the authors' repository, see docs/results.md)::

    python -m benchmarks.l1_testbed --map path/to/full_mr_map.txt --sectors path/to/full_mr_map_abs.txt \\
        --seeds 0,1 planner.n_explore=50

``--skill-epsilon 0.1`` gives the oracle's training option runs a random action one step in ten,
a stand-in for a learned L0 (longer runs, failures, deaths): on seed 0 the preset of 2026-12-22
then needs 2.13M frames for the 24 rooms instead of 1.13M, with 21 rooms at 524k and 22 at
1.40M, the stall the learned L0 shows (docs/results.md).

Prints one JSON line per seed: frames to each number of rooms, to all of them, the rooms never
reached, explore runs and their frames, renewals, predicted states, episodes, frames/s. ``--eval-every 250000`` also evaluates the planner
with the oracle's skills as daqn-train's ``eval=original`` does (12,500 steps at L0 epsilon
0.001, episodes cut at 4,500 steps) and runs on to ``--frames``: the evaluation reward at each
check, the first check at 0.95 or more and the lowest after it.
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np
import yaml
from omegaconf import OmegaConf

from daqn.agents.daqn_agent import make_planner
from daqn.envs.factory import make_env
from daqn.planner.oracle import OracleL0, gym_envs_of
from daqn.planner.planner import EXPLORE
from daqn.presets import preset_config

STEP_CAP = 500  # env.step_cap: an option run's longest
MAX_STEPS = 10_000  # env.max_steps of conf/env/toy_mr.yaml
EVAL_FRAMES, EVAL_EPSILON, EVAL_MAX_STEPS = 12_500, 0.001, 4_500  # conf/eval/original.yaml


def evaluate(planner, env, oracle, rng, frames: int, max_steps: int) -> float:
    """Mean episode reward of ``frames`` evaluation steps, as daqn-train evaluates: the planner
    over its evaluation options (explore where it has none), the oracle's skills at its epsilon,
    episodes cut at ``max_steps``; the planner is restored afterwards."""
    before = planner.state_dict()
    gym_env, projection = gym_envs_of(env)[0], env.projection
    _, info = gym_env.reset(seed=int(rng.integers(2**31)))
    state, preds = project(projection, info)
    planner.observe_state(state, preds)
    returns, ret, t, episode_steps = [], 0.0, 0, 0
    while t < frames:
        choice = planner.choose(state, preds, evaluate=True)
        steps, run_return, state, preds, terminated, ended = play_option(
            gym_env, projection, oracle, rng, choice, episode_steps, max_steps, step_limit=frames - t)
        t, episode_steps, ret = t + steps, episode_steps + steps, ret + run_return
        planner.record(choice, run_return, state, preds, terminated)
        if ended:
            returns.append(ret)
            ret, episode_steps = 0.0, 0
            _, info = gym_env.reset()
            state, preds = project(projection, info)
            planner.observe_state(state, preds)
    planner.load_state_dict(before)
    return sum(returns) / len(returns) if returns else ret


def play_option(gym_env, projection, oracle, rng, choice, episode_steps: int, max_steps: int,
                step_limit: float = float("inf"), on_state=None):
    """One option run as daqn-train ends it: the abstract state changes, the episode ends (or
    reaches ``max_steps``), ``STEP_CAP`` steps or ``step_limit`` steps. Explore runs act
    uniformly at random, options play the oracle's plan; ``on_state(state, steps)`` sees every
    state reached. Returns ``(steps, return, state, predicates, terminated, episode ended)``."""
    ret, steps = 0.0, 0
    while True:
        action = int(rng.integers(4)) if choice.option == EXPLORE else oracle.action_for(0, choice.start, choice.goal)
        _, reward, terminated, truncated, info = gym_env.step(action)
        steps, ret = steps + 1, ret + reward
        state, preds = project(projection, info)
        if on_state is not None:
            on_state(state, steps)
        ended = terminated or truncated or episode_steps + steps >= max_steps
        if ended or steps >= min(STEP_CAP, step_limit) or (state != choice.start).any():
            return steps, ret, state, preds, bool(terminated), ended


def project(projection, info) -> tuple[np.ndarray, np.ndarray]:
    a, p = projection.project(info)
    return np.asarray(a, np.int64).reshape(-1), np.asarray(p, bool).reshape(-1)


def run(seed: int, frames: int, map_file=None, sector_file=None, overrides=(), preset: str = "daqn",
        eval_every: int = 0, eval_frames: int = EVAL_FRAMES, eval_epsilon: float = EVAL_EPSILON,
        eval_from: int = 0, skill_epsilon: float = 0.0) -> dict:
    """One seed until every room is found or ``frames`` env steps; the result as a dict. With
    ``eval_every``, an evaluation every ``eval_every`` steps (``eval=original``'s protocol by
    default; the first at ``eval_from`` when given), and the run goes on to ``frames`` after the
    last room. ``skill_epsilon``: the chance of a random action in a training option run, a
    stand-in for a learned L0's imperfect skills (longer runs, failures, deaths)."""
    files = {k: v for k, v in (("map_file", map_file), ("sector_file", sector_file)) if v}
    env = make_env("toy_mr", seed=seed, lives=1, max_steps=MAX_STEPS, step_cap=STEP_CAP, **files)
    if eval_every:
        eval_env = make_env("toy_mr", seed=seed + 1, lives=1, max_steps=EVAL_MAX_STEPS, step_cap=STEP_CAP, **files)
        eval_oracle, eval_rng = OracleL0(eval_env, seed=seed + 1, epsilon=eval_epsilon), np.random.default_rng(seed + 1)
    evals, next_eval = {}, eval_from or eval_every
    cfg = preset_config(preset, "toy_mr").agent
    for item in overrides:
        key, value = item.split("=", 1)
        OmegaConf.update(cfg, key, yaml.safe_load(value), merge=True)
    planner = make_planner(env.abstraction, cfg.planner, head_capacity=10**6, seed=seed, projection=env.projection)
    oracle, gym_env, projection = OracleL0(env, seed=seed, epsilon=skill_epsilon), gym_envs_of(env)[0], env.projection
    num_rooms = len(gym_env.grid_map.rooms)
    rng = np.random.default_rng(seed)

    _, info = gym_env.reset(seed=seed)
    state, preds = project(projection, info)
    planner.observe_state(state, preds)
    rooms, first, t, episodes, episode_steps, episode_start = {int(state[0])}, {1: 0}, 0, 0, 0, True
    explore_frames = 0
    t0 = time.perf_counter()

    def new_room(state, steps: int) -> None:
        if int(state[0]) not in rooms:
            rooms.add(int(state[0]))
            first[len(rooms)] = t + steps

    def evaluate_due() -> None:
        nonlocal next_eval
        while eval_every and t >= next_eval:
            evals[next_eval] = round(evaluate(planner, eval_env, eval_oracle, eval_rng, eval_frames, EVAL_MAX_STEPS), 3)
            next_eval += eval_every

    while t < frames and (eval_every or len(rooms) != num_rooms):
        evaluate_due()
        choice = planner.choose(state, preds, episode_start=episode_start)
        episode_start = False
        steps, ret, state, preds, terminated, ended = play_option(
            gym_env, projection, oracle, rng, choice, episode_steps, MAX_STEPS, on_state=new_room)
        t, episode_steps = t + steps, episode_steps + steps
        explore_frames += steps if choice.option == EXPLORE else 0
        planner.record(choice, ret, state, preds, terminated)
        if ended:
            _, info = gym_env.reset()
            state, preds = project(projection, info)
            planner.observe_state(state, preds)
            episodes, episode_steps, episode_start = episodes + 1, 0, True
    if eval_every:
        evaluate_due()  # the checks the last option run reached
        eval_env.close()
    env.close()
    high = [f for f, r in evals.items() if r >= 0.95]
    return {"seed": seed, "overrides": list(overrides), "skill_epsilon": skill_epsilon, "frames": t, "rooms": len(rooms),
            "all_rooms_at": first.get(num_rooms), "frames_to_rooms": first,
            "rooms_missing": [list(gym_env.rooms[r]) for r in range(num_rooms) if r not in rooms],
            "states": planner.model.num_states, "explore_runs": int(planner.model.explore_count.view().sum()),
            "explore_rounds": planner.explore_rounds, "predicted_states": planner.predicted_states,
            "episodes": episodes, "explore_frames": explore_frames,
            **({"evals": evals, "first_eval_0.95_at": high[0] if high else None,
                "lowest_eval_after": min((r for f, r in evals.items() if high and f > high[0]), default=None)}
               if eval_every else {}),
            "fps": round(t / (time.perf_counter() - t0))}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("overrides", nargs="*", help="agent keys, e.g. planner.n_explore=50")
    parser.add_argument("--seeds", default="0")
    parser.add_argument("--frames", type=float, default=3e6)
    parser.add_argument("--map", default=None, help="map file (default: the project's Toy MR map)")
    parser.add_argument("--sectors", default=None, help="sector file of --map")
    parser.add_argument("--preset", default="daqn")
    parser.add_argument("--eval-every", type=float, default=0,
                        help="evaluate every this many frames (eval=original: 12,500 steps at L0 epsilon 0.001) "
                             "and run on to --frames")
    parser.add_argument("--eval-frames", type=float, default=EVAL_FRAMES, help="steps per evaluation")
    parser.add_argument("--eval-from", type=float, default=0, help="frame of the first evaluation")
    parser.add_argument("--skill-epsilon", type=float, default=0.0,
                        help="chance of a random action in training option runs (a learned L0's imperfection)")
    args = parser.parse_args(argv)
    for seed in (int(s) for s in args.seeds.split(",")):
        print(json.dumps(run(seed, int(args.frames), args.map, args.sectors, args.overrides, args.preset,
                             int(args.eval_every), int(args.eval_frames), eval_from=int(args.eval_from),
                             skill_epsilon=args.skill_epsilon)), flush=True)


if __name__ == "__main__":
    main()
