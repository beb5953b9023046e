"""Which L0 target lets one head learn Four Rooms' first option from random runs.

The start room's option "leave for the left room" (22 steps through a maze) is learnt offline:
random option runs from the start (reward 1 on entering the left room, terminal on leaving the
room, 500-step cap) fill a dataset once; then each variant fits a fresh GridMLP head with
DDQNMMCLoss and a hard target copy every ``copy`` updates, and every ``check`` updates the greedy
head (epsilon 0.01) is run 10 times from the start. A tabular Q-iteration on the same data is the
reference. Prints one JSON object: greedy successes out of 10 per check, per variant.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python -m benchmarks.l0_target [updates] [runs]``
(defaults 8000 updates, 300 runs; about 1 minute a variant on this machine).
"""
from __future__ import annotations

import json
import sys

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.objectives import HardUpdate

from daqn.agents.loss import DDQNMMCLoss
from daqn.agents.qnet import GridMLP, make_q_module
from daqn.envs.gridworld.env import GridWorldEnv

GAMMA = 0.99
# (name, beta, action_gap alpha, target copy every N updates)
VARIANTS = [
    ("ddqn_mmc_paper_copy500", 0.1, 0.0, 500),
    ("ddqn_mmc_copy50", 0.1, 0.0, 50),
    ("ddqn_copy50", 0.0, 0.0, 50),
    ("ddqn_mmc_al0.5_copy100", 0.1, 0.5, 100),
    ("ddqn_mmc_al0.5_copy50", 0.1, 0.5, 50),
]


class StartRoomOption:
    """Four Rooms' start room as an option MDP: reward 1 for entering the target room."""

    def __init__(self, seed: int = 0):
        self.env = GridWorldEnv()
        self.env.reset(seed=seed)
        self.start_room = self.env.get_state().room
        self.target = self.env.room_index((1, 1))
        self.rng = np.random.default_rng(seed)

    def cell(self) -> tuple:
        s = self.env.get_state()
        return s.room, s.x, s.y

    def run(self, act=None, epsilon: float = 1.0, cap: int = 500):
        obs, _ = self.env.reset()
        steps = []
        for _ in range(cap):
            a = int(self.rng.integers(4)) if act is None or self.rng.random() < epsilon else act(obs)
            before = self.cell()
            nxt, _, terminated, _, _ = self.env.step(a)
            room = self.env.get_state().room
            done = room != self.start_room or terminated
            steps.append((obs, a, float(room == self.target), nxt, done, before, self.cell()))
            obs = nxt
            if done:
                break
        return steps, steps[-1][2] > 0


def dataset(task: StartRoomOption, runs: int) -> tuple[TensorDict, list]:
    rows, raw = [], []
    for _ in range(runs):
        steps, _ = task.run()
        g, returns = 0.0, []
        for s in reversed(steps):
            g = s[2] + GAMMA * g
            returns.append(g)
        rows += [(*s[:5], ret) for s, ret in zip(steps, reversed(returns))]
        raw += steps
    col = lambda j, dtype: torch.tensor(np.array([r[j] for r in rows]), dtype=dtype)
    n = len(rows)
    td = TensorDict(
        observation=col(0, torch.uint8), head=torch.ones(n, dtype=torch.long), action=col(1, torch.long),
        mc_return=col(5, torch.float32),
        next=TensorDict(observation=col(3, torch.uint8), option_reward=col(2, torch.float32),
                        option_done=col(4, torch.bool), batch_size=[n]),
        batch_size=[n],
    )
    return td, raw


def tabular_successes(task: StartRoomOption, raw: list) -> int:
    q: dict = {}
    for _ in range(200):
        for _, a, r, _, done, before, after in raw:
            q.setdefault(before, np.zeros(4))[a] = r + (0.0 if done else GAMMA * q.get(after, np.zeros(4)).max())
    greedy = lambda obs: int(q.get(task.cell(), np.zeros(4)).argmax())
    return sum(task.run(greedy, epsilon=0.01)[1] for _ in range(10))


def fit(task: StartRoomOption, data: TensorDict, beta: float, alpha: float, copy: int,
        updates: int, check: int, seed: int = 0) -> list[int]:
    torch.manual_seed(seed)
    q = make_q_module(GridMLP(task.env.observation_space.shape), 4, capacity=2)
    q.module.ensure_heads(2)
    loss = DDQNMMCLoss(q, gamma=GAMMA, beta=beta, action_gap=alpha)
    target = HardUpdate(loss, value_network_update_interval=copy)
    opt = torch.optim.Adam(loss.parameters(), 1e-3)
    g = torch.Generator().manual_seed(seed)

    def greedy(obs):
        with torch.no_grad():
            return int(q.module(torch.as_tensor(obs)[None], torch.ones(1, dtype=torch.long))[0].argmax())

    out = []
    for it in range(1, updates + 1):
        batch = data[torch.randint(len(data), (32,), generator=g)]
        value = loss(batch)["loss"]
        opt.zero_grad()
        value.backward()
        torch.nn.utils.clip_grad_norm_(loss.parameters(), 10.0)
        opt.step()
        target.step()
        if it % check == 0:
            out.append(sum(task.run(greedy, epsilon=0.01)[1] for _ in range(10)))
    return out


def main(updates: int = 8000, runs: int = 300) -> dict:
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)  # as daqn-train does
    task = StartRoomOption()
    data, raw = dataset(task, runs)
    random_rate = np.mean([task.run()[1] for _ in range(200)])
    result = {"transitions": len(data), "random_success": float(random_rate),
              "tabular_greedy_successes": tabular_successes(task, raw), "check_every": 1000}
    for name, beta, alpha, copy in VARIANTS:
        result[name] = fit(task, data, beta, alpha, copy, updates, 1000)
    return result


if __name__ == "__main__":
    args = [int(a) for a in sys.argv[1:3]]
    print(json.dumps(main(*args)))
