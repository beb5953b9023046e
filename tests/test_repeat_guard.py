"""RepeatGuard and agent.acting=no_repeat: from a cell, the least tried actions first (no greedy loops)."""
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Categorical
from torchrl.envs import GymEnv, check_env_specs

from daqn.agents.policy import make_policy
from daqn.agents.qnet import GridMLP, make_q_module
from daqn.envs.factory import make_env
from daqn.envs.repeat_guard import MASK_KEY, RepeatGuard, ensure_repeat_guard
from daqn.errors import ConfigError
from daqn.planner.planner import EXPLORE

UP, RIGHT, DOWN, LEFT = range(4)


def start_option(td):
    """The root keys of a running explore option: the env then counts option_steps (0 at its start)."""
    return td.set("option_id", torch.tensor(EXPLORE)).set("option_steps", torch.tensor(0))


def step(env, td, action):
    td = env.step(td.set("action", torch.tensor(action)))
    moved = not torch.equal(td["observation"], td["next", "observation"])
    return env.step_mdp(td), moved


def test_the_mask_allows_the_actions_tried_least_often_from_this_cell_in_this_run():
    env = make_env("four_rooms", seed=0, step_cap=10_000)  # the agent starts against the top wall
    check_env_specs(env)
    td = start_option(env.reset())
    assert td[MASK_KEY].all()
    td, moved = step(env, td, UP)
    assert not moved and td[MASK_KEY].tolist() == [False, True, True, True]
    td, moved = step(env, td, UP)  # repeated anyway (a random action may): still the most tried
    assert not moved and td[MASK_KEY].tolist() == [False, True, True, True]
    # a random walk against counts kept here: per cell, the actions tried least often are allowed
    counts: dict = {td["observation"].numpy().tobytes(): [2, 0, 0, 0]}
    g, piled = torch.Generator().manual_seed(0), 0
    for _ in range(300):
        action = int(torch.randint(4, (), generator=g))
        counts.setdefault(td["observation"].numpy().tobytes(), [0] * 4)[action] += 1
        td, moved = step(env, td, action)
        here = counts.get(td["observation"].numpy().tobytes(), [0] * 4)
        assert td[MASK_KEY].tolist() == [c == min(here) for c in here]
        piled += int((~td[MASK_KEY]).sum() >= 2)
    assert piled > 0 and int(td["option_steps"]) == 302
    # a new option run starts its counts afresh
    td, moved = step(env, start_option(td), RIGHT)
    assert td[MASK_KEY].tolist() == ([True] * 4 if moved else [True, False, True, True])
    assert env.reset()[MASK_KEY].all()


def test_the_mask_never_rules_out_every_action_and_resets_per_env():
    guard = RepeatGuard(2)
    obs, running = torch.zeros(2, 3), torch.ones(2, dtype=torch.long)
    first = guard._step(TensorDict(observation=obs, action=torch.tensor([0, 1]), option_steps=running,
                                   batch_size=[2]), TensorDict(observation=obs.clone(), batch_size=[2]))
    assert first[MASK_KEY].tolist() == [[False, True], [True, False]]
    second = guard._step(TensorDict(observation=obs, action=torch.tensor([1, 1]), option_steps=running,
                                    batch_size=[2]), TensorDict(observation=obs.clone(), batch_size=[2]))
    # env 0 has now tried both actions once: both allowed again; env 1 tried action 1 twice
    assert second[MASK_KEY].tolist() == [[True, True], [True, False]]
    reset = guard._reset(TensorDict(_reset=torch.tensor([False, True]), action_mask=second[MASK_KEY],
                                    batch_size=[2]), TensorDict(batch_size=[2]))
    assert reset[MASK_KEY].tolist() == [[True, True], [True, True]]
    third = guard._step(TensorDict(observation=obs, action=torch.tensor([0, 0]), option_steps=running,
                                   batch_size=[2]), TensorDict(observation=obs.clone(), batch_size=[2]))
    assert third[MASK_KEY].tolist() == [[False, True], [False, True]]  # env 1's counts went with its reset
    with pytest.raises(ValueError, match="num_actions must be >= 1"):
        RepeatGuard(0)
    with pytest.raises(KeyError, match="RepeatGuard: the step has no"):
        guard._step(TensorDict(observation=obs, batch_size=[2]), TensorDict(observation=obs, batch_size=[2]))


def wall_loving_policy(action_mask_key):
    """A head whose greedy order is up > right > down > left from every cell (a constant Q)."""
    q = make_q_module(GridMLP(tuple(make_env("four_rooms").observation_spec["observation"].shape), hidden=(8,)),
                      num_actions=4, capacity=2)
    with torch.no_grad():
        for p in q.parameters():
            p.zero_()
        q.module.head_bias[0] = torch.tensor([3.0, 2.0, 1.0, 0.0])
    return make_policy(q, Categorical(4), action_mask_key=action_mask_key)


@pytest.mark.parametrize("guarded", [False, True])
def test_a_greedy_head_that_prefers_the_wall_walks_the_room_only_with_the_guard(guarded):
    env = make_env("four_rooms", seed=0, step_cap=10_000)
    policy = wall_loving_policy(MASK_KEY if guarded else None)
    td = start_option(env.reset()).set("head", torch.tensor(0)).set("epsilon", torch.tensor(0.0))
    still, longest, cells = 0, 0, set()
    for _ in range(200):
        out = env.step(policy(td))
        still = still + 1 if torch.equal(out["observation"], out["next", "observation"]) else 0
        longest = max(longest, still)
        cells.add(out["next", "observation"].numpy().tobytes())
        td = env.step_mdp(out)
    # without the guard it presses up into the wall for ever; with it no action is repeated from a
    # cell before the others, so a constant preference walks on through the room
    assert ((longest < 4) and len(cells) > 10) if guarded else (longest == 200 and len(cells) == 1)


def test_no_repeat_agents_read_the_mask_and_guard_the_envs_that_lack_it():
    from hydra import compose, initialize_config_dir
    from hydra.errors import InstantiationException
    from hydra.utils import instantiate

    from daqn.train import CONF_DIR

    with initialize_config_dir(config_dir=CONF_DIR, version_base=None):
        cfg = compose("config", overrides=["agent=daqn", "agent.replay.capacity=100"])
        paper = compose("config", overrides=["agent=daqn_paper", "agent.replay.capacity=100"])
    assert cfg.agent.acting == "no_repeat" and paper.agent.acting == "epsilon_greedy"
    env = make_env("four_rooms", seed=0)
    agent = instantiate(cfg.agent, env=env, device="cpu", seed=0, _recursive_=False)
    greedy = [m for m in agent.l0_policy.modules() if type(m).__name__ == "QValueModule"]
    assert [m.action_mask_key for m in greedy] == [MASK_KEY]
    # an env of one's own without the guard gets one; one that cannot take a transform is refused
    plain = make_env("four_rooms", seed=0)
    plain.transform.pop(-1)  # the grid env's own RepeatGuard
    assert MASK_KEY not in plain.observation_spec.keys()
    agent.skills.eval_policy_for(plain)
    assert MASK_KEY in plain.observation_spec.keys() and isinstance(plain.transform[-1], RepeatGuard)
    with pytest.raises(ConfigError, match="agent.acting=no_repeat reads 'action_mask'"):
        ensure_repeat_guard(GymEnv("CartPole-v1"))
    with pytest.raises(InstantiationException, match="agent.acting='greedy' is unknown"):
        instantiate(cfg.agent, env=env, device="cpu", seed=0, _recursive_=False, acting="greedy")
