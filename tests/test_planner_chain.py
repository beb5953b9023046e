"""RMaxPlanner on the hand-made chain MDP (tests/chain_env.py) with a scripted L0."""
import os
import pickle
import sys

import numpy as np
import pytest

from daqn.planner import EXPLORE, RMaxPlanner
from daqn.planner.planner import PAIR_MIN_EVAL_RUNS, HeadCapacityError

sys.path.insert(0, os.path.dirname(__file__))  # tests/chain_mdp.py, however pytest imports us
from chain_mdp import (DOOR_ROOM, KEY_ROOM, START_ROOM, is_goal, predicates, reachable_states,  # noqa: E402
                       scripted_action, start_state, step_action)

STEP_CAP = 10


def run_option(choice, state, rng):
    """Scripted L0 run: returns (end state, summed reward, terminal)."""
    goal = None if choice.option == EXPLORE else choice.goal
    s = state
    for _ in range(STEP_CAP):
        s = step_action(s, scripted_action(s, goal, rng))
        if s != state:
            break
    return s, float(is_goal(s)), is_goal(s)


def run_episodes(planner, option_runs, rng, evaluate=False, max_runs_per_episode=60):
    """Drive the planner for ``option_runs`` option runs; returns (goal reached count, log)."""
    s, reached, log, in_episode = start_state(), 0, [], 0
    for _ in range(option_runs):
        choice = planner.choose(s, predicates(s), evaluate=evaluate)
        end, r, term = run_option(choice, s, rng)
        planner.record(choice, r, end, predicates(end), term)
        log.append((s, choice.option, end))
        s, in_episode = end, in_episode + 1
        if term or in_episode >= max_runs_per_episode:
            reached += int(term)
            s, in_episode = start_state(), 0
    return reached, log


def make(m=3, n_explore=5, **kw):
    return RMaxPlanner(4, 2, m=m, n_explore=n_explore, gamma=0.95, seed=0, **kw)


def test_discovers_everything_backtracks_for_key_and_reaches_goal():
    planner, rng = make(n_explore=12), np.random.default_rng(0)
    reached, _ = run_episodes(planner, 800, rng)
    assert set(planner.model.state_attrs) == reachable_states()
    assert reached >= 1
    # the learned greedy plan (no optimism) goes back for the key, then through the door
    s, path = start_state(), [start_state()]
    for _ in range(12):
        choice = planner.choose(s, predicates(s), evaluate=True)
        assert choice.option != EXPLORE
        s = tuple(int(v) for v in choice.goal)
        path.append(s)
        if is_goal(s):
            break
    assert is_goal(path[-1])
    rooms = [p[0] for p in path]
    assert rooms[:3] == [START_ROOM, KEY_ROOM, KEY_ROOM]  # left, then pick up the key
    assert (DOOR_ROOM, 0, 1, 1) in path  # unlocked with the key
    # the locked door cannot be passed without the key: no option leads there
    q = planner.q_values((DOOR_ROOM, 0, 0, 0), predicates((DOOR_ROOM, 0, 0, 0)), evaluate=True)
    goals = {planner.model.goal_of(planner.model.state_index[(DOOR_ROOM, 0, 0, 0)], o) for o in q}
    assert all(g[0] != DOOR_ROOM + 1 for g in goals)


def test_explore_options_retire_after_n_explore():
    planner, rng = make(m=2, n_explore=4), np.random.default_rng(1)
    run_episodes(planner, 600, rng)
    counts = np.asarray(planner.model.explore_count)
    pairs = np.bincount(planner.model.pair_state, minlength=planner.model.num_states)
    assert counts.max() <= 4
    non_goal = [i for i, s in enumerate(planner.model.state_attrs) if not is_goal(s)]
    assert all(counts[i] == 4 for i in non_goal)
    assert planner.stats()["explore_options_left"] == int((pairs == 0).sum())


def test_explore_kept_when_state_has_no_other_option():
    planner = make(m=2, n_explore=2)
    dead = (0, 0, 0, 0)
    for _ in range(5):  # explore from a dead end never leaves it
        choice = planner.choose(dead, predicates(dead))
        assert choice.option == EXPLORE and choice.epsilon == 1.0 and choice.head == 0
        planner.record(choice, 0.0, dead, predicates(dead), False)
    assert planner.model.explore_count[0] == 5
    assert EXPLORE in planner.q_values(dead, predicates(dead))


def test_options_without_predicates_are_shared_across_key_states():
    planner = make()
    no_key, with_key = (0, 0, 0, 0), (0, 1, 1, 0)
    planner.observe_state(no_key, predicates(no_key))
    for _ in range(3):  # learn move-right 0 -> 1 without the key
        c = planner.choice_for(no_key, predicates(no_key), EXPLORE) if planner.model.num_options == 0 \
            else planner.choice_for(no_key, predicates(no_key), 0)
        end = (1, 0, 0, 0)
        planner.record(c, 0.0, end, predicates(end), False)
    o = planner.model.find_option(((0, 0, 1),), predicates(no_key))
    assert o is not None and planner.model.tries[o] == 2
    planner.record(planner.choice_for(no_key, predicates(no_key), o), 0.0, (1, 0, 0, 0),
                   predicates((1, 0, 0, 0)), False)
    # with the key: the same option applies and is already known, never tried from here
    s = planner.observe_state(with_key, predicates(with_key))
    assert o in planner.model.applicable_options(s)
    assert planner.model.tries[o] >= planner.vi.m
    assert planner.model.goal_of(s, o) == (1, 1, 1, 0)
    assert o in planner.q_values(with_key, predicates(with_key), evaluate=True)


def test_predicates_split_locked_and_unlocked_door_dynamics():
    planner, rng = make(n_explore=12), np.random.default_rng(3)
    run_episodes(planner, 800, rng)
    locked, unlocked = (DOOR_ROOM, 0, 0, 0), (DOOR_ROOM, 0, 1, 1)
    left = ((0, DOOR_ROOM, DOOR_ROOM - 1),)
    o_locked = planner.model.find_option(left, predicates(locked))
    o_unlocked = planner.model.find_option(left, predicates(unlocked))
    assert o_locked is not None and o_unlocked is not None and o_locked != o_unlocked
    s = planner.model.state_index[unlocked]
    assert o_locked not in planner.model.applicable_options(s)
    # move-right out of the door room exists only with the door open
    right = planner.model.find_option(((0, DOOR_ROOM, DOOR_ROOM + 1),), predicates(unlocked))
    assert right is not None
    assert right not in planner.model.applicable_options(planner.model.state_index[locked])


def _two_option_state(m=2):
    """A state with option 0 tried m times (known, leads to a dull state) and option 1 untried."""
    planner = make(m=m, n_explore=2)
    a, b, c = (0, 0, 0, 0), (1, 0, 0, 0), (0, 1, 0, 0)
    for end in (b, c):  # explore discovers both options, then retires
        planner.record(planner.choice_for(a, predicates(a), EXPLORE), 0.0, end, predicates(end), False)
    o_b = planner.model.find_option(((0, 0, 1),), predicates(a))
    o_c = planner.model.find_option(((1, 0, 1),), predicates(a))
    for _ in range(m):
        planner.record(planner.choice_for(a, predicates(a), o_b), 0.0, b, predicates(b), False)
    return planner, a, o_b, o_c


def test_rmax_optimism_prefers_untried_options():
    planner, a, o_b, o_c = _two_option_state()
    q = planner.q_values(a, predicates(a))
    assert EXPLORE not in q  # retired: 2 executions, other options exist
    assert q[o_c] == pytest.approx(planner.vi.vmax)
    assert q[o_b] < q[o_c]
    for _ in range(5):
        assert planner.choose(a, predicates(a)).option == o_c


def test_evaluation_mode_uses_known_options_only():
    planner, a, o_b, o_c = _two_option_state()
    q = planner.q_values(a, predicates(a), evaluate=True)
    assert set(q) == {o_b}
    choice = planner.choose(a, predicates(a), evaluate=True)
    assert choice.option == o_b and choice.evaluation and choice.epsilon == planner.min_epsilon
    planner.evaluate_mode = True
    assert planner.choose(a, predicates(a)).option == o_b
    # nothing known anywhere: evaluation falls back to explore
    fresh = make()
    assert fresh.choose(a, predicates(a), evaluate=True).option == EXPLORE


def test_epsilon_follows_evaluation_success():
    planner, a, o_b, o_c = _two_option_state()
    assert planner.epsilon_of(o_b) == 1.0  # no evaluation run yet
    b, c = (1, 0, 0, 0), (0, 1, 0, 0)
    for end in (b, b, b, c):
        planner.record(planner.choice_for(a, predicates(a), o_b, evaluation=True), 0.0, end,
                       predicates(end), False)
    assert planner.epsilon_of(o_b) == pytest.approx(0.25)
    assert planner.choice_for(a, predicates(a), o_b).epsilon == pytest.approx(0.25)
    for _ in range(30):
        planner.record(planner.choice_for(a, predicates(a), o_b, evaluation=True), 0.0, b,
                       predicates(b), False)
    assert planner.epsilon_of(o_b) == planner.min_epsilon  # window full of successes
    assert planner.epsilon_of(EXPLORE) == 1.0
    # about eval_fraction of the runs are evaluation runs
    planner2 = make(eval_fraction=0.3)
    planner2.record(planner2.choice_for(a, predicates(a), EXPLORE), 0.0, b, predicates(b), False)
    choices = [planner2.choose(a, predicates(a)) for _ in range(800)]
    flags = [c.evaluation for c in choices if c.option != EXPLORE]
    assert len(flags) > 200 and 0.2 < np.mean(flags) < 0.4
    assert all(c.epsilon == planner2.min_epsilon for c in choices if c.evaluation)


def test_heads_and_capacity_error():
    planner = make(head_capacity=3)
    a = (0, 0, 0, 0)
    planner.record(planner.choice_for(a, predicates(a), EXPLORE), 0.0, (1, 0, 0, 0),
                   predicates((1, 0, 0, 0)), False)
    planner.record(planner.choice_for(a, predicates(a), EXPLORE), 0.0, (0, 1, 0, 0),
                   predicates((0, 1, 0, 0)), False)
    assert planner.choice_for(a, predicates(a), 1).head == 2
    with pytest.raises(HeadCapacityError, match=r"head_capacity=3 .*agent\.network\.head_capacity=6"):
        planner.record(planner.choice_for(a, predicates(a), EXPLORE), 0.0, (0, 0, 1, 0),
                       predicates((0, 0, 1, 0)), False)


def test_state_dict_roundtrip_is_picklable_and_equivalent():
    planner, rng = make(), np.random.default_rng(4)
    run_episodes(planner, 200, rng)
    blob = pickle.dumps(planner.state_dict())
    clone = make()
    clone.load_state_dict(pickle.loads(blob))
    assert clone.stats()["l1_states"] == planner.stats()["l1_states"]
    np.testing.assert_allclose(clone.values(), planner.values(), atol=1e-3)
    s = start_state()
    assert clone.choose(s, predicates(s)).option == planner.choose(s, predicates(s)).option
    with pytest.raises(ValueError, match="num_attributes"):
        RMaxPlanner(3, 2).load_state_dict(planner.state_dict())


def test_graph_export_and_png(tmp_path):
    from daqn.planner.graph import draw_graph, to_networkx

    planner, rng = make(n_explore=12), np.random.default_rng(0)
    run_episodes(planner, 300, rng)
    g = to_networkx(planner, describe=lambda a: f"r{a[0]}k{a[1]}")
    m = planner.model
    assert g.number_of_nodes() == m.num_states
    assert set(g.edges) == set(m.transitions)
    s0, s1 = m.state_index[start_state()], m.state_index[(KEY_ROOM, 0, 0, 0)]
    edge = g.edges[s0, s1]
    assert edge["count"] >= 1 and edge["tries"] >= planner.vi.m
    assert edge["success_rate"] == 1.0  # the scripted L0 never misses a feasible goal
    assert g.nodes[s0]["label"] == f"r{START_ROOM}k0"
    path = draw_graph(planner, tmp_path / "graph.png")
    with open(path, "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"


def test_drawn_labels_keep_what_tells_the_states_apart():
    from daqn.planner.graph import short_labels

    labels = {0: "room=1 sector=0 keys=0", 1: "room=1 sector=3 keys=0", 2: "room=1 sector=3 keys=1"}
    assert short_labels(labels) == ({0: "sector=0 keys=0", 1: "sector=3 keys=0", 2: "sector=3 keys=1"}, "room=1")
    assert short_labels({0: "room=1 sector=0"}) == ({0: "room=1 sector=0"}, "")  # one node: all of it
    assert short_labels({0: "1,0", 1: "1,2"}) == ({0: "1,0", 1: "1,2"}, "")  # no shared words


def test_graph_of_600_states_draws_without_scipy(tmp_path):
    """A 500+ state graph crashed a 1M-frame oracle run on the original Toy MR (spring layout -> scipy)."""
    from daqn.planner.graph import draw_graph, graph_layout, to_networkx

    planner = RMaxPlanner(2, 1)
    for room in range(24):
        for sector in range(25):
            planner.observe_state((room, sector), (False,))
    g = to_networkx(planner)
    pos = graph_layout(g)
    assert len(pos) == 600
    radius = {room: {round(float(np.hypot(*pos[n])), 6) for n in g.nodes if g.nodes[n]["abstract"][0] == room}
              for room in range(24)}
    assert all(len(r) == 1 for r in radius.values())  # one ring per room
    assert len({next(iter(r)) for r in radius.values()}) == 24
    with open(draw_graph(planner, tmp_path / "big.png"), "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"


def _one_head_two_start_states():
    """Option "room 0 -> 1" works 10 times from a and fails 3 times from a2 (key collected)."""
    a, a2, b = (0, 0, 0, 0), (0, 0, 1, 0), (1, 0, 0, 0)
    planner = make()
    planner.record(planner.choice_for(a, predicates(a), EXPLORE), 0.0, b, predicates(b), False)
    o_b = planner.model.find_option(((0, 0, 1),), predicates(a))
    s_a2 = planner.observe_state(a2, predicates(a2))
    assert o_b in planner.model.applicable_options(s_a2)  # one head, two start states
    for _ in range(10):
        planner.record(planner.choice_for(a, predicates(a), o_b, evaluation=True), 0.0, b, predicates(b), False)
    for _ in range(3):
        planner.record(planner.choice_for(a2, predicates(a2), o_b, evaluation=True), 0.0, a2,
                       predicates(a2), False)
    return planner, a, a2, o_b


def test_per_start_state_windows_are_kept_but_the_epsilon_is_the_options():
    planner, a, a2, o_b = _one_head_two_start_states()
    m = planner.model
    pairs = [m.pair_of(m.state_index[x], o_b) for x in (a, a2)]
    assert [m.pair_success_rate(p) for p in pairs] == [1.0, 0.0]
    # the paper: every run of the option acts on its pooled window (7 of the last 10)
    assert planner.epsilon_of(o_b) == pytest.approx(0.3)
    assert planner.choice_for(a, predicates(a), o_b).epsilon == pytest.approx(0.3)
    assert planner.choice_for(a2, predicates(a2), o_b).epsilon == pytest.approx(0.3)
    # a pair's rate needs min_runs evaluation runs from its start state
    a3 = (0, 0, 1, 1)
    planner.observe_state(a3, predicates(a3))
    planner.record(planner.choice_for(a3, predicates(a3), o_b, evaluation=True), 0.0, a3, predicates(a3), False)
    p3 = m.pair_of(m.state_index[a3], o_b)
    assert m.pair_success_rate(p3) == 0.0 and m.pair_success_rate(p3, PAIR_MIN_EVAL_RUNS) is None
    assert planner.epsilon_of(o_b) == pytest.approx(0.4)
    restored = make()  # the windows survive a checkpoint (its pairs are replayed in another order)
    restored.load_state_dict(pickle.loads(pickle.dumps(planner.state_dict())))
    r = restored.model
    assert [list(r.pair_eval_results[r.pair_of(r.state_index[x], o_b)]) for x in (a, a2, a3)] == \
        [list(m.pair_eval_results[m.pair_of(m.state_index[x], o_b)]) for x in (a, a2, a3)]
    assert restored.epsilon_of(o_b) == pytest.approx(0.4)


def test_report_lists_the_start_state_a_head_fails_from():
    from daqn.planner_report import planner_report

    planner, a, a2, o_b = _one_head_two_start_states()
    report = planner_report(planner, ["room", "x", "collected", "door"])
    assert report["weakest_options"] == []  # pooled: 7 of the last 10 evaluation runs
    (row,) = report["weakest_start_states"]
    assert row == {"state": "room=0 x=0 collected=1 door=0", "option": o_b, "evaluation_runs": 3,
                   "success_rate": 0.0, "option_success_rate": pytest.approx(0.7)}
