"""Evaluate a saved run again, under an evaluation protocol of your choice.

Why: a training run evaluates at ``eval.epsilon`` (0.01, as the paper) and keeps only its last
checkpoint; whether a shortfall comes from the agent or from the random actions of the protocol
(a random step next to a trap ends a single-life episode) needs the same checkpoint evaluated
at another epsilon, for longer, or on other evaluation seeds.

``python -m daqn.evaluate RUN_DIR [--protocol original] [--epsilon 0.01] [--frames 20000] [--seed S]``
(or a ``checkpoint.pt``) prints one JSON object: ``mean_return``, the number of finished
``episodes``, how many of them scored each return (``returns``), and for DAQN the evaluation's
option runs and successes and the (start state, option) pairs that failed most, by how their
runs ended (``option_failures``). Nothing is written back: the checkpoint is read only.
"""
from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

CONF_EVAL_DIR = Path(__file__).resolve().parent.parent / "conf" / "eval"


def protocols() -> list[str]:
    """The evaluation protocols of ``conf/eval/`` (quick, paper, original)."""
    return sorted(p.stem for p in CONF_EVAL_DIR.glob("*.yaml"))


def add_acting_argument(parser: argparse.ArgumentParser) -> None:
    from daqn.agents.strategies import ACTINGS

    parser.add_argument("--acting", choices=ACTINGS, default=None,
                        help="how L0 picks its action (default: as the run did, its agent.acting)")


def agent_from_checkpoint(ckpt: dict, cfg, env, device: str = "cpu", acting: str | None = None):
    """The run's agent, rebuilt on ``env`` from ``cfg`` (its config as ``saved_run_config``
    completes it) and loaded without its replay (a one-slot buffer: the tools act, they do not
    train); ``acting`` replaces the run's ``agent.acting`` (how its L0 would do under the other)."""
    from hydra.utils import instantiate

    extra = {"acting": acting} if acting is not None else {}
    agent = instantiate(cfg.agent, env=env, device=device, seed=int(cfg.get("seed", 0)),
                        _recursive_=False, replay={**cfg.agent.replay, "capacity": 1}, **extra)
    state = dict(ckpt["agent"])
    state.pop("replay", None)
    agent.load_state_dict(state)
    return agent


def evaluate_checkpoint(ckpt: dict, frames: int, epsilon: float, seed: int | None = None,
                        max_episode_steps: int | None = None, acting: str | None = None) -> dict:
    """``agent.evaluate`` of a loaded checkpoint for ``frames`` env frames, evaluation episodes cut
    at ``max_episode_steps`` agent steps (None: the env's own limit), L0 acting as ``acting``
    (None: as the run did); the report as a dict."""
    from hydra.utils import instantiate

    from daqn.config import saved_run_config
    from daqn.train import EVAL_SEED_OFFSET, eval_episode_limit, seed_everything

    cfg = saved_run_config(ckpt.get("config", {}))
    if seed is None:
        seed = int(cfg.get("seed", 0)) + EVAL_SEED_OFFSET
    seed_everything(seed)  # the random actions too: the same seed gives the same report
    env = instantiate(cfg.env, seed=0, _recursive_=False)
    eval_env = instantiate(cfg.env, seed=seed, _recursive_=False, **eval_episode_limit(cfg.env, max_episode_steps))
    try:
        agent = agent_from_checkpoint(ckpt, cfg, env, acting=acting)
        steps = max(frames // int(cfg.env.get("frame_skip", 1)), 1)
        report: dict = {}
        mean = agent.evaluate(eval_env, steps, epsilon, report=report)
    finally:
        env.close()
        eval_env.close()
    returns = report.pop("returns")
    return {"frames_trained": ckpt.get("frames"), "epsilon": epsilon, "eval_frames": frames,
            "max_episode_steps": max_episode_steps, "eval_seed": seed, "acting": agent.skills.acting and agent.skills.acting.name,
            "mean_return": mean, "episodes": len(returns),
            "returns": {f"{r:g}": n for r, n in sorted(Counter(returns).items())}, **report}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("path", help="a run directory or its checkpoint.pt")
    parser.add_argument("--protocol", choices=protocols(), default=None,
                        help="an evaluation protocol of conf/eval/ (its epsilon, frames and episode cap; "
                             "--epsilon, --frames and --max-episode-steps override them)")
    parser.add_argument("--epsilon", type=float, default=None, help="L0 random-action probability (0 = greedy; "
                        "default 0.01)")
    parser.add_argument("--frames", type=int, default=None, help="env frames to evaluate for (default 20000)")
    parser.add_argument("--max-episode-steps", type=int, default=None,
                        help="cut evaluation episodes after this many agent steps (default: the env's limit)")
    parser.add_argument("--seed", type=int, default=None,
                        help="evaluation env seed (default: the one the run's own evaluations use)")
    add_acting_argument(parser)
    args = parser.parse_args(argv)
    chosen = {"epsilon": 0.01, "frames": 20_000, "max_episode_steps": None}
    if args.protocol:
        from omegaconf import OmegaConf

        protocol = OmegaConf.load(Path(CONF_EVAL_DIR) / f"{args.protocol}.yaml")
        chosen.update({key: protocol[key] for key in chosen})
    chosen.update({key: value for key in chosen if (value := getattr(args, key)) is not None})
    if not 0.0 <= chosen["epsilon"] <= 1.0 or chosen["frames"] < 1 or (chosen["max_episode_steps"] or 1) < 1:
        parser.error(f"need 0 <= --epsilon <= 1, --frames >= 1 and --max-episode-steps >= 1 (got {chosen})")
    from daqn.checkpoint import load_run_or_exit

    path, ckpt = load_run_or_exit(parser, args.path)
    if "config" not in ckpt or "agent" not in ckpt:
        parser.error(f"{path} is not a daqn-train checkpoint (no config or agent state)")
    report = {"checkpoint": str(path), "protocol": args.protocol,
              **evaluate_checkpoint(ckpt, chosen["frames"], chosen["epsilon"], args.seed, chosen["max_episode_steps"],
                                  args.acting)}
    print(json.dumps(report))
    return report


if __name__ == "__main__":
    main()
