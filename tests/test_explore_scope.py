"""Shared explore budgets (agent.planner.explore_scope=local, daqn/planner/explore_scope.py)."""
import os
import sys

import numpy as np
import pytest

from daqn.planner import EXPLORE, RMaxPlanner
from daqn.planner.explore_scope import explore_groups
from daqn.planner.strategies import PlannerStrategies

sys.path.insert(0, os.path.dirname(__file__))
from chain_mdp import predicates, start_state  # noqa: E402
from test_planner_chain import run_episodes  # noqa: E402

# attributes: room, sector, keys_held, key_a (room 0's key), door_b (room 1's door, both sides)
STATES = {
    "start": (0, 0, 0, 0, 0),
    "at_key": (0, 1, 0, 0, 0),
    "got_key": (0, 1, 1, 1, 0),
    "start_with_key": (0, 0, 1, 1, 0),
    "door_left": (1, 0, 1, 1, 0),
    "door_opened": (1, 0, 0, 1, 1),
    "door_right": (2, 0, 1, 1, 0),
    "door_opened_right": (2, 0, 0, 1, 1),
    "far": (3, 0, 0, 0, 0),
    "far_after": (3, 0, 0, 1, 1),
    "far_with_key": (3, 0, 1, 1, 0),
}
NAMES = list(STATES)
LOCATION = (0, 1)


def groups_after(*transitions):
    attrs = np.array([STATES[n] for n in NAMES])
    pairs = [(NAMES.index(a), NAMES.index(b)) for a, b in transitions]
    g = explore_groups(attrs, np.zeros((len(NAMES), 1), bool), pairs, LOCATION)
    return lambda a, b: g[NAMES.index(a)] == g[NAMES.index(b)]


def test_objects_of_other_locations_share_but_carried_attributes_do_not():
    same = groups_after(("at_key", "got_key"), ("door_left", "door_opened"), ("door_right", "door_opened_right"))
    # key_a changed at (0,0) only, door_b at both sides of the door: objects; keys_held: carried
    assert same("far", "far_after")  # only other locations' objects differ
    assert not same("far", "far_with_key")  # keys held matter everywhere
    assert not same("door_left", "door_opened")  # a location's own object matters there
    assert not same("at_key", "got_key")
    assert not same("start", "start_with_key")  # keys held differ
    assert not same("start", "far")  # other location


def test_before_a_key_is_spent_holding_it_is_a_new_state_everywhere():
    # only the pickup is known: key_a and keys_held changed at the same one location, so neither
    # is known to be an object and both stay in every group (the paper's per-state behaviour)
    same = groups_after(("at_key", "got_key"))
    assert not same("far", "far_after")
    assert not same("far", "far_with_key")
    # no transition changed anything but the location yet: a location is one group
    nothing = groups_after()
    assert nothing("far", "far_after") and nothing("far", "far_with_key")
    assert not nothing("start", "far")


def test_groups_follow_predicates():
    attrs = np.array([STATES["far"], STATES["far"]])
    g = explore_groups(attrs, np.array([[False], [True]]), [], LOCATION)
    assert g[0] != g[1]


def run_chain(scope, seed, option_runs=800):
    planner = RMaxPlanner(4, 2, m=3, n_explore=12, gamma=0.95, seed=seed, joint_attributes=[[0]],
                          strategies=PlannerStrategies.named(explore_scope=scope))
    reached, _ = run_episodes(planner, option_runs, np.random.default_rng(seed))
    return reached, int(planner.model.explore_count.view().sum()), planner


@pytest.mark.parametrize("seed", [0, 1])
def test_chain_solved_with_fewer_explore_runs(seed):
    reached_s, explore_s, _ = run_chain("state", seed)
    reached_l, explore_l, planner = run_chain("local", seed)
    assert reached_s and reached_l
    assert explore_l < explore_s
    # states behind the opened door reuse the budgets their rooms spent before it opened
    groups = planner.strategies.budgets.groups(planner.model)
    assert len(np.unique(groups)) < planner.model.num_states
    s = start_state()
    assert planner.choose(s, predicates(s), evaluate=True).option != EXPLORE


def test_bad_scope_is_rejected_and_no_location_makes_every_state_its_own():
    with pytest.raises(ValueError, match="explore_scope='room' is unknown"):
        PlannerStrategies.named(explore_scope="room")
    # an abstraction without a location group (a user's quadrants): no objects to leave out
    planner = RMaxPlanner(2, 1, strategies=PlannerStrategies.named(explore_scope="local"))
    assert planner.strategies.budgets.shared and planner.vi.budgets.location == (0, 1)
    attrs = np.array([[0, 0], [0, 1], [1, 1]])
    assert len(set(explore_groups(attrs, np.zeros((3, 1), bool), [(0, 1), (1, 2)], (0, 1)).tolist())) == 3


def test_scope_survives_a_checkpoint():
    _, _, planner = run_chain("local", 0, option_runs=300)
    clone = RMaxPlanner.from_config(planner.state_dict()["config"])
    clone.load_state_dict(planner.state_dict())
    assert clone.config["explore_scope"] == "local"
    np.testing.assert_array_equal(clone.vi.explore_active(clone.model), planner.vi.explore_active(planner.model))


def rooms_planner(scope, explored, known, gamma=0.9, seen=()):
    """A planner over one-attribute rooms (plus a constant) with N_explore = 1 and m = 2: the
    ``seen`` rooms observed first, one explore run along each ``explored`` move (discovering it),
    then m runs of each ``known`` move."""
    planner = RMaxPlanner(2, 0, m=2, n_explore=1, gamma=gamma, seed=0, joint_attributes=[[0]],
                          strategies=PlannerStrategies.named(explore_scope=scope))
    for state in seen:
        planner.observe_state(state, ())
    for start, end in explored:
        choice = planner.choose(start, ())
        assert choice.option == EXPLORE  # nothing known from here yet
        planner.record(choice, 0.0, end, (), False)
    for start, end in known * 2:
        (option,) = planner.model.applicable_options(planner.observe_state(start, ()))
        planner.record(planner.choice_for(start, (), option), 0.0, end, (), False)
    return planner


S, A, B, C, D = (9, 0), (0, 0), (1, 0), (2, 0), (5, 0)


@pytest.mark.parametrize("scope", ["state", "local"])
def test_stranded_state_explores_under_local_scope(scope):
    """Rooms a and b, both moves known, both explore budgets spent, no reward; the only option
    left to try starts in the start room s, which nothing leads back to (a new episode does).
    Greedy R-Max walks a known move; the local scope explores instead."""
    planner = rooms_planner(scope, explored=[(S, A), (A, B), (B, A)], known=[(A, B), (B, A)])
    assert not planner.vi.explore_active(planner.model).any() and planner.explore_rounds == 1
    assert not planner.vi.reaches_optimism(planner.model, planner.observe_state(A, ()))
    assert planner.vi.reaches_optimism(planner.model, planner.observe_state(S, ()))  # s -> a untried
    chosen = planner.choose(A, ())
    if scope == "local":
        assert chosen.option == EXPLORE and planner.stranded_runs == 1
    else:
        assert chosen.option != EXPLORE and planner.stranded_runs == 0
    assert planner.choose(A, (), evaluate=True).option != EXPLORE  # evaluation never explores here


def test_a_far_but_reachable_target_is_not_stranded():
    """Rooms a-b-c, only c still has its explore run; with gamma 0.05 its value at a is tiny
    (0.25% of R-Max), yet the search finds it and the planner walks there."""
    planner = rooms_planner("local", explored=[(A, B), (B, C)], known=[(A, B), (B, C)], gamma=0.05)
    s_a, s_c = planner.observe_state(A, ()), planner.observe_state(C, ())
    assert planner.vi.explore_active(planner.model)[s_c]
    assert 0 < planner.values()[s_a] < 0.01 * planner.vi.vmax
    assert planner.vi.reaches_optimism(planner.model, s_a)
    assert planner.choose(A, ()).option != EXPLORE and planner.stranded_runs == 0


@pytest.mark.parametrize("scope, rounds", [("state", 1), ("local", 2)])
def test_budgets_grow_once_nothing_is_left_anywhere(scope, rounds):
    """Rooms a and b with every budget spent and every option known: the local scope gives every
    state N_explore more runs (and keeps that in its checkpoint); the paper's scope does not."""
    planner = rooms_planner(scope, explored=[(A, B), (B, A)], known=[(A, B), (B, A)])
    assert planner.explore_rounds == rounds
    assert planner.vi.explore_active(planner.model).all() == (scope == "local")
    assert planner.choose(A, ()).option == (EXPLORE if scope == "local" else 0)
    clone = RMaxPlanner.from_config(planner.state_dict()["config"])
    clone.load_state_dict(planner.state_dict())
    assert clone.explore_rounds == rounds and clone.vi.n_explore == rounds


def death_room_planner(d_alive=False):
    """Rooms a and b under the local scope (N_explore = 1, m = 2): the first round of budgets is
    spent and renewed; in the second, a's explore run falls into room d and dies, and the move
    a -> d, tried m times, always ends the episode there (``d_alive``: an episode starts in d once)."""
    planner = rooms_planner("local", explored=[(A, B), (B, A)], known=[(A, B), (B, A)])
    assert planner.explore_rounds == 2
    c = planner.choose(A, ())
    assert c.option == EXPLORE
    planner.record(c, 0.0, D, (), True)
    if d_alive:
        planner.observe_state(D, ())
    (to_d,) = [o for o in planner.model.applicable_options(planner.observe_state(A, ()))
               if planner.model.option_diff[o] == ((0, A[0], D[0]),)]
    for _ in range(2):
        planner.record(planner.choice_for(A, (), to_d), 0.0, D, (), True)
    c = planner.choose(B, ())
    assert c.option == EXPLORE
    planner.record(c, 0.0, A, (), False)
    return planner


def test_a_room_seen_only_at_death_does_not_hold_back_new_budgets():
    """d has no options and so keeps its explore run, but no run can start there: once a and b
    have spent theirs, every budget grows."""
    planner = death_room_planner()
    s_d = planner.model.state_index[D]
    assert not planner.model.alive[s_d] and planner.vi.explore_active(planner.model)[s_d]
    assert planner.explore_rounds == 3
    assert planner.choose(A, ()).option == EXPLORE and planner.stranded_runs == 0


def test_a_way_that_always_ends_the_episode_is_no_way_out():
    """Room d reached alive once (an episode started there) keeps its explore run, so budgets do
    not grow; from a the only way to d always dies, so a is stranded and explores."""
    planner = death_room_planner(d_alive=True)
    assert planner.explore_rounds == 2
    s_a = planner.observe_state(A, ())
    assert planner.vi.optimism_sources(planner.model)[planner.model.state_index[D]]
    assert not planner.vi.reaches_optimism(planner.model, s_a)
    assert planner.choose(A, ()).option == EXPLORE and planner.stranded_runs == 1
    clone = RMaxPlanner.from_config(planner.state_dict()["config"])
    clone.load_state_dict(planner.state_dict())
    np.testing.assert_array_equal(clone.model.alive.view(), planner.model.alive.view())


@pytest.mark.parametrize("episode_start", [False, True])
def test_budgets_grow_when_an_episode_starts_out_of_reach_of_everything_left(episode_start):
    """Rooms s -> a <-> b, every move known and every budget spent but room x's, which no known
    move leads to (a key configuration reached once): the planner is stranded in s, where
    episodes start. Mid-episode it explores once; at an episode's start the budgets grow."""
    planner = rooms_planner("local", explored=[(S, A), (A, B), (B, A)], known=[(S, A), (A, B), (B, A)],
                            seen=[(7, 0)])  # room x, reached alive, its explore run unused
    assert planner.explore_rounds == 1 and planner.vi.optimism_sources(planner.model).any()
    assert not planner.vi.reaches_optimism(planner.model, planner.observe_state(S, ()))
    chosen = planner.choose(S, (), episode_start=episode_start)
    assert planner.explore_rounds == (2 if episode_start else 1)
    assert planner.stranded_runs == (0 if episode_start else 1)
    assert chosen.option == EXPLORE  # s's own budget is back (or s explores, stranded)
    assert planner.choose(S, (), evaluate=True, episode_start=True).option != EXPLORE
    assert planner.explore_rounds == (2 if episode_start else 1)  # evaluation never renews


def test_no_budgets_grow_before_a_state_is_reached_alive():
    """Only episode ends seen so far (a model filled by hand, or from terminal runs): nothing to
    draw a budget on, so replanning neither loops nor renews."""
    planner = RMaxPlanner(2, 0, m=2, n_explore=1, joint_attributes=[[0]],
                          strategies=PlannerStrategies.named(explore_scope="local"))
    planner.model.add_state(A, ())
    planner.replan()
    assert planner.explore_rounds == 1


def test_grown_budgets_do_not_follow_a_resume_with_per_state_budgets():
    planner = rooms_planner("local", explored=[(A, B), (B, A)], known=[(A, B), (B, A)])
    assert planner.explore_rounds == 2
    config = {**planner.state_dict()["config"], "explore_scope": "state"}
    clone = RMaxPlanner.from_config(config)
    clone.load_state_dict(planner.state_dict())
    assert clone.explore_rounds == 1 and clone.vi.n_explore == 1


@pytest.mark.parametrize("env_name, l0", [("toy_mr", "oracle"), ("montezuma", "dqn"), ("venture", "dqn")])
def test_hydra_config_selects_the_scope(env_name, l0):
    """Every domain's abstraction names the joint location the shared budgets are keyed on."""
    from cli import build_agent

    _, env, eval_env, agent = build_agent(f"env={env_name}", f"agent.l0={l0}", "agent.planner.explore_scope=local")
    planner = agent.planner
    assert planner.config["explore_scope"] == "local" and planner.strategies.budgets.shared
    room, sector = agent.spec.index("room"), agent.spec.index("sector")
    assert planner.vi.budgets.location == tuple(sorted((room, sector)))
    for e in (env, eval_env):
        e.close()


def test_unknown_scope_is_refused_by_the_config():
    from hydra.errors import InstantiationException

    from cli import build_agent

    with pytest.raises(InstantiationException, match="explore_scope='room' is unknown"):
        build_agent("env=toy_mr", "agent.l0=oracle", "agent.planner.explore_scope=room")


def test_predicted_states_join_the_model_through_known_options_only():
    # attributes (room, flag): "room 0 -> 1" is learnt with flag 0 and "room 0 -> 2" always ended the
    # episode; then (0, 1) is reached. Predicted: (1, 1) joins the model, (2, 1) does not
    def planner(unseen):
        p = RMaxPlanner(2, 1, m=2, n_explore=5, strategies=PlannerStrategies.named(
            unseen_states=unseen, predicates=lambda a: np.array([False])))
        go, fall = p.model.add_option(((0, 0, 1),), [False]), p.model.add_option(((0, 0, 2),), [False])
        p.observe_state([0, 0], [False])
        for _ in range(2):
            p.record(p.choice_for([0, 0], [False], go), 0.0, [1, 0], [False], terminal=False)
            p.record(p.choice_for([0, 0], [False], fall), 0.0, [2, 0], [False], terminal=True)
        p.observe_state([0, 1], [False])
        p.replan(True)
        return p.model, p

    (m_stay, stay), (m, predicted) = planner("stay"), planner("predicted")
    assert (1, 1) not in m_stay.state_index and stay.predicted_states == 0
    assert (1, 1) in m.state_index and m.alive[m.state_index[(1, 1)]] and predicted.predicted_states == 1
    assert (2, 1) not in m.state_index  # its only outcome ended the episode
    assert predicted.stats()["predicted_states"] == 1
    with pytest.raises(Exception, match="unseen_states='guess' is unknown"):
        PlannerStrategies.named(unseen_states="guess")


def test_a_counted_attribute_groups_as_none_or_some():
    attrs = np.array([STATES[n] for n in NAMES] + [(1, 0, 2, 1, 0), (1, 0, 0, 1, 0)])
    two, none, one = len(NAMES), len(NAMES) + 1, NAMES.index("door_left")
    pairs = [(NAMES.index("at_key"), NAMES.index("got_key")), (one, NAMES.index("door_opened"))]
    for counted, two_is_one in (((), False), ((2,), True)):
        g = explore_groups(attrs, np.zeros((len(attrs), 1), bool), pairs, LOCATION, counted)
        assert (g[two] == g[one]) == two_is_one  # at the door holding two keys, or one
        assert g[none] != g[one]  # holding none stays apart: the door cannot be opened
