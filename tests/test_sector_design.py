"""The project's sector designs let a random explore option discover every step of the solution."""
import pytest

from daqn.envs import make_env
from daqn.planner.discovery import GOAL, random_walk_outcomes, shortest_solution, solution_discovery, _Abstraction
from daqn.planner.oracle import gym_envs_of

# With N_explore = 100 explore runs a state, p >= 0.03 finds a transition with probability 0.95.
MIN_DISCOVERY = 0.03


@pytest.mark.parametrize("name", ["four_rooms", "toy_mr"])
def test_every_solution_step_is_discoverable_by_a_random_walk(name):
    steps = solution_discovery(make_env(name, lives=1))
    assert steps[-1][1] == GOAL
    worst = min(steps, key=lambda s: s[2])
    assert worst[2] >= MIN_DISCOVERY, f"{name}: {worst[0]} -> {worst[1]} found with p={worst[2]:.4f}"


def test_a_long_tight_rope_in_one_sector_is_not_discoverable():
    # the whole rope room (5,2) as a single sector: a random walk dies before it reaches the far end
    env = make_env("toy_mr", lives=1, use_sectors=False)
    steps = solution_discovery(env)
    assert min(p for _, _, p in steps) < MIN_DISCOVERY


def test_outcomes_are_a_distribution_over_exits_death_and_staying():
    env = make_env("four_rooms", lives=1)
    u = gym_envs_of(env)[0]
    abstract_of = _Abstraction(u, env.projection)
    start = shortest_solution(u)[0]
    short, full = random_walk_outcomes(u, abstract_of, start, 40), random_walk_outcomes(u, abstract_of, start, 500)
    assert 0 < sum(short.values()) < sum(full.values()) <= 1 + 1e-9
    assert abstract_of(start) not in full  # staying inside is not an outcome
