"""OracleL0 on the real Four Rooms grid world (daqn/envs/gridworld) and with the collector."""
import os
import sys

import pytest
import torch

from daqn.planner import RMaxPlanner
from daqn.planner.collector import PlannerCollector
from daqn.planner.oracle import OracleL0

factory = pytest.importorskip("daqn.envs.factory")
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from cli import build_agent  # noqa: E402


def run_option(env, oracle, goal, max_steps=60):
    """Play the oracle from the env's current state until the abstract state changes."""
    td = env.reset()
    start = td["abstract"].clone()
    n = start.shape[-1]
    for step in range(1, max_steps + 1):
        td.set("head", torch.tensor(1))
        td.set("option_start", start)
        td.set("option_goal", torch.tensor(goal, dtype=torch.int64).reshape(n))
        td.set("option_steps", torch.tensor(step - 1))
        td.set("epsilon", torch.tensor(0.0))
        td = oracle(td)
        out, td = env.step_and_maybe_reset(td)
        nxt = out["next", "abstract"]
        if not torch.equal(nxt, start) or out["next", "done"].any():
            return nxt.tolist(), step
    return td["abstract"].tolist(), max_steps


def test_oracle_reaches_adjacent_room_and_fails_where_no_path():
    env = factory.make_env("four_rooms", seed=0, step_cap=100)
    oracle = OracleL0(env, seed=0)
    start = env.reset()["abstract"].tolist()
    assert start == [1, 0, 0, 0]  # room 1, no key, key 0 there, door 0 locked
    end, steps = run_option(env, oracle, [0, 0, 0, 0])
    assert end == [0, 0, 0, 0] and steps <= 30  # BFS path through the maze (22 steps)
    searches = oracle.searches
    end2, steps2 = run_option(env, oracle, [0, 0, 0, 0])  # cached plan: no new search
    assert end2 == end and steps2 == steps and oracle.searches == searches
    # diagonal room and the room behind the locked door: no path inside room 1 -> skill fails
    failures = oracle.failures
    for goal in ([2, 0, 0, 0], [3, 0, 0, 0]):
        td = env.reset()
        td.set("option_start", td["abstract"].clone())
        td.set("option_goal", torch.tensor(goal))
        oracle(td)
    assert oracle.failures == failures + 2
    # the search left the live env where it was
    u = env.base_env._env.unwrapped
    assert u.get_state() == u.start_state()


def test_explore_under_oracle_is_random():
    env = factory.make_env("four_rooms", seed=0, step_cap=100)
    oracle = OracleL0(env, seed=0)
    td = env.reset()
    td.set("option_start", td["abstract"].clone())
    td.set("option_goal", torch.full((4,), -1, dtype=torch.int64))
    actions = {int(oracle(td)["action"]) for _ in range(40)}
    assert len(actions) == 4 and oracle.searches == 0


def test_oracle_epsilon_replaces_plan_steps_by_random_ones():
    env = factory.make_env("four_rooms", seed=0, step_cap=100)
    td = env.reset()
    td.set("option_start", td["abstract"].clone())
    td.set("option_goal", torch.tensor([0, 0, 0, 0]))  # the room next door: a plan exists
    planned = int(OracleL0(env, seed=0)(td)["action"])
    assert {int(OracleL0(env, seed=0, epsilon=0.0)(td)["action"]) for _ in range(20)} == {planned}
    noisy = OracleL0(env, seed=0, epsilon=1.0)
    assert len({int(noisy(td)["action"]) for _ in range(40)}) == 4
    with pytest.raises(ValueError, match="epsilon"):
        OracleL0(env, epsilon=1.5)


def test_oracle_agent_is_evaluated_at_the_asked_epsilon():
    """eval.epsilon reaches the oracle too: random steps spoil options a greedy oracle finishes."""
    # m = 1 for a quick model; weak-option retries (m_weak 300) would spend these 2,000 frames elsewhere
    _, env, eval_env, agent = build_agent("agent.l0=oracle", "agent.name=daqn_oracle", "agent.planner.m=1",
                                          "agent.planner.m_weak=null")
    for _, batch in zip(range(20), agent.make_collector(env, 100, 2000)):
        agent.observe(batch)
    greedy, noisy = {}, {}
    agent.evaluate(eval_env, 1500, epsilon=0.0, report=greedy)
    agent.evaluate(eval_env, 1500, epsilon=1.0, report=noisy)
    rate = {k: r["option_successes"] / max(r["option_runs"], 1) for k, r in (("greedy", greedy), ("noisy", noisy))}
    assert greedy["option_runs"] >= 20 and rate["greedy"] >= 0.95 and rate["noisy"] < 0.8, rate
    # the report names the failing (state, option) pairs and how their runs ended
    for r in (greedy, noisy):
        rows = r["option_failures"]
        assert sum(row["failures"] for row in rows) <= r["option_runs"] - r["option_successes"]
        for row in rows:
            ends = {k: row[k] for k in ("terminated", "timeout", "other") if k in row}
            assert ends and sum(ends.values()) == row["failures"] and row["state"].startswith("room=")
    assert noisy["option_failures"] and noisy["option_failures"][0]["failures"] >= 1


def test_planner_with_oracle_skills_succeeds():
    env = factory.make_env("four_rooms", seed=0, step_cap=500)
    oracle = OracleL0(env, seed=0)
    planner = RMaxPlanner(4, 3, m=2, n_explore=2, gamma=0.95, seed=0)
    collector = PlannerCollector(env, oracle, planner, frames_per_batch=100, total_frames=1500)
    for _ in collector:
        pass
    model = planner.model
    tried = [o for o in range(model.num_options) if model.tries[o] > 0]
    assert planner.stats()["l1_states"] >= 2 and len(tried) >= 2
    rate = sum(model.successes[o] for o in tried) / sum(model.tries[o] for o in tried)
    assert rate >= 0.9, rate


def test_oracle_rejects_envs_without_grid_api():
    from chain_env import ChainEnv

    with pytest.raises(TypeError, match="gymnasium env"):
        OracleL0(ChainEnv())


def test_evaluation_leaves_the_planner_as_it_was():
    """Evaluation frames are not training frames: nothing seen in them may reach the L1 model."""
    import pickle

    _, env, eval_env, agent = build_agent("agent.l0=oracle", "agent.name=daqn_oracle")
    for _, batch in zip(range(10), agent.make_collector(env, 100, 1000)):
        agent.observe(batch)
    before = pickle.dumps(agent.planner.state_dict())
    runs_before = agent.planner.option_runs
    agent.evaluate(eval_env, 3000)
    assert agent.planner.option_runs == runs_before
    assert pickle.dumps(agent.planner.state_dict()) == before
