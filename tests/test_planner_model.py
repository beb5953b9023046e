"""FactoredModel structure and ValueIteration against a slow reference implementation."""
import numpy as np
import pytest

from daqn.planner import FactoredModel, ValueIteration, apply_diff, diff_applies, diff_between
from daqn.planner.diffs import AbsoluteDiffs, CountedDiffs
from daqn.planner.model import UNDISCOVERED
from daqn.planner.strategies import PerStateOutcomes, PlannerStrategies, PooledOutcomes, TriedOptions


def test_diff_apply_roundtrip_and_errors():
    d = diff_between([1, 2, 3], [1, 5, 0])
    assert d == ((1, 2, 5), (2, 3, 0))
    assert diff_applies((7, 2, 3), d) and not diff_applies((7, 2, 4), d)
    assert apply_diff((7, 2, 3), d) == (7, 5, 0)
    with pytest.raises(ValueError, match="shapes differ"):
        diff_between([1, 2], [1, 2, 3])
    m = FactoredModel(3, 1)
    with pytest.raises(ValueError, match="expected 3 attributes"):
        m.add_state([1, 2], [True])
    with pytest.raises(ValueError, match="non-empty"):
        m.add_option((), [True])


def test_joint_attributes_enter_the_diff_together():
    # (room, sector, keys): room and sector are the paper's one "location" attribute
    assert diff_between((5, 0, 1), (5, 2, 1), joint=((0, 1),)) == ((0, 5, 5), (1, 0, 2))
    assert diff_between((5, 0, 1), (5, 2, 1)) == ((1, 0, 2),)
    assert diff_between((5, 0, 1), (5, 0, 0), joint=((0, 1),)) == ((2, 1, 0),)  # keys stay factored
    m = FactoredModel(3, 0)
    here, elsewhere = m.add_state((5, 0, 0), ()), m.add_state((6, 0, 0), ())
    o = m.add_option(diff_between((5, 0, 0), (5, 2, 0), joint=((0, 1),)), ())
    assert m.applicable_options(here) == [o] and m.applicable_options(elsewhere) == []
    with_key = m.add_state((5, 0, 1), ())
    assert m.applicable_options(with_key) == [o]


def random_model(rng, n_states=40, n_opts=15, n_attr=3, n_pred=1, runs=300, diffs=None):
    m = FactoredModel(n_attr, n_pred, diffs=diffs)
    for _ in range(n_states):
        m.add_state(rng.integers(0, 3, n_attr), rng.integers(0, 2, n_pred).astype(bool))
    for _ in range(n_opts):
        i = int(rng.integers(n_attr))
        a, b = rng.choice(3, 2, replace=False)
        m.add_option(((i, int(a), int(b)),), rng.integers(0, 2, n_pred).astype(bool))
    for _ in range(runs):
        o = int(rng.integers(m.num_options))
        k = int(rng.integers(4))
        diff = m.option_diff[o] if k < 2 else (() if k == 2 else ((int(rng.integers(n_attr)), 1, 2),))
        m.record_outcome(o, diff, reward=float(rng.random()), terminal=bool(rng.random() < 0.2))
    return m


@pytest.mark.parametrize("diffs", [AbsoluteDiffs(), CountedDiffs((1,))], ids=["absolute", "counted"])
def test_applicability_is_incremental_and_matches_brute_force(diffs):
    rng = np.random.default_rng(0)
    m = random_model(rng, diffs=diffs)
    got = {(s, o) for s, o in zip(m.pair_state, m.pair_option)}
    want = {(s, o) for s in range(m.num_states) for o in range(m.num_options)
            if m.state_preds[s] == m.option_preds[o] and diffs.applies(m.state_attrs[s], m.option_diff[o])}
    assert got == want and len(got) == len(m.pair_state)
    # every (pair, outcome) entry exists once and points where it should
    for p, out, nxt in zip(m.entry_pair, m.entry_outcome, m.entry_next):
        s, d = m.pair_state[p], m.outcome_diff[out]
        assert m.outcome_option[out] == m.pair_option[p]
        if not diffs.applies(m.state_attrs[s], d):
            assert nxt == s
        else:
            target = diffs.apply(m.state_attrs[s], d)
            assert nxt == m.state_index.get(target, UNDISCOVERED)
    n_entries = sum(len(m.option_outcomes[m.pair_option[p]]) for p in range(len(m.pair_state)))
    assert len(m.entry_pair) == n_entries


def test_option_goals_follow_the_brute_force_and_see_a_goal_state_added_later():
    rng = np.random.default_rng(1)
    m = random_model(rng, n_states=25, n_opts=10, runs=0)

    def brute(s):
        options = sorted(m.applicable_options(s))
        return options, [m.state_index.get(m.goal_of(s, o), -1) for o in options]

    assert all(m.option_goals(s) == brute(s) for s in range(m.num_states))
    s, o = next((s, o) for s in range(m.num_states) for o, g in zip(*m.option_goals(s)) if g == -1)
    goal = m.add_state(m.goal_of(s, o), m.state_preds[s])  # the goal state is seen: the table follows
    assert dict(zip(*m.option_goals(s)))[o] == goal
    assert all(m.option_goals(t) == brute(t) for t in range(m.num_states))


def test_new_state_resolves_pending_outcomes():
    m = FactoredModel(1, 0)
    s0 = m.add_state([0], [])
    o = m.add_option(((0, 0, 1),), [])
    m.record_outcome(o, ((0, 0, 1),), 0.0, False)
    assert m.entry_next == [UNDISCOVERED]
    s1 = m.add_state([1], [])
    assert m.entry_next == [s1] and s0 == 0


def reference_vi(m, gamma, rmax, mm, n_explore, optimistic, iters=3000):
    """Slow loop-over-states value iteration (the paper's Algorithm 1 with R-Max)."""
    vmax = rmax / (1 - gamma)
    V = np.zeros(m.num_states)
    for _ in range(iters):
        Vn = np.zeros_like(V)
        for s in range(m.num_states):
            opts = m.applicable_options(s)
            qs = []
            if optimistic and (m.explore_count[s] < n_explore or not opts):
                qs.append(vmax)
            for o in opts:
                if m.tries[o] < mm:
                    if optimistic:
                        qs.append(vmax)
                    continue
                q = m.reward_sum[o] / m.tries[o]
                for d, out in m.option_outcomes[o].items():
                    c = m.outcome_count[out]
                    if c == 0:
                        continue
                    t = c / m.tries[o]
                    e = m.outcome_terminal[out] / c
                    # an outcome that does not apply here, or leads to a state never seen: no change
                    nxt = m.state_index.get(apply_diff(m.state_attrs[s], d)) if diff_applies(m.state_attrs[s], d) else s
                    v = V[s] if nxt is None else V[nxt]
                    q += gamma * t * (1 - e) * v
                qs.append(q)
            Vn[s] = max(qs) if qs else 0.0
        V = Vn
    return V


@pytest.mark.parametrize("optimistic", [True, False])
def test_vectorised_vi_equals_reference(optimistic):
    rng = np.random.default_rng(1)
    m = random_model(rng)
    for s in range(m.num_states):
        m.explore_count[s] = int(rng.integers(0, 4))
    vi = ValueIteration(gamma=0.9, rmax=1.0, m=15, n_explore=2, tol=1e-10, max_iters=5000)
    V, Q, sweeps = vi.solve(m, None, optimistic)
    ref = reference_vi(m, 0.9, 1.0, 15, 2, optimistic, iters=400)
    assert 1 < sweeps < 5000
    np.testing.assert_allclose(V, ref, atol=1e-6)
    assert np.isfinite(Q).sum() > 0
    # warm start from the solution converges immediately to the same values
    V2, _, sweeps2 = vi.solve(m, V, optimistic)
    assert sweeps2 <= 2
    np.testing.assert_allclose(V2, V, atol=1e-8)


def pooled_sector_model():
    """Attributes (room, sector): "sector 1 -> 3" succeeds in half its 10 runs in room 1 (which has
    a sector 3); from (0, 1) the pooled option predicts (0, 3), never seen. Every explore option
    is retired. Returns ``(model, option, here, there, goal)``."""
    m = FactoredModel(2, 0)
    here, there, goal = m.add_state([0, 1], []), m.add_state([1, 1], []), m.add_state([1, 3], [])
    o = m.add_option(((1, 1, 3),), [])
    for k in range(10):
        m.record_outcome(o, ((1, 1, 3),) if k % 2 else (), 0.0, False)
    for s in (here, there, goal):
        m.explore_count[s] = 5
        m.alive[s] = True
    return m, o, here, there, goal


def test_a_pooled_outcome_into_a_state_never_seen_is_not_optimistic():
    # room 0 has no sector 3, so from (0, 1) the option can only fail
    m, o, here, there, goal = pooled_sector_model()
    vi = ValueIteration(gamma=0.9, rmax=1.0, m=10, n_explore=5, tol=1e-10, max_iters=5000)
    V, Q, _ = vi.solve(m, None, optimistic=True)
    # (0, 3) was never seen: the success outcome counts as staying put, so V(0, 1) has no
    # optimism left (before: 0.9 * 0.5 * vmax = 4.5, and the planner retried the option forever)
    assert V[here] == pytest.approx(0.0, abs=1e-6)
    assert V[there] == pytest.approx(0.9 * 0.5 * V[goal] / (1 - 0.9 * 0.5), abs=1e-6)
    # once (0, 3) is seen, the pooled outcome points at it again
    new = m.add_state([0, 3], [])
    m.explore_count[new] = 0
    V, _, _ = vi.solve(m, None, optimistic=True)
    assert V[here] > 1.0


def test_a_weak_option_keeps_its_rmax_value_until_m_weak_tries():
    # states 0 -> 1 by option o; state 1's explore option is retired and it has no other option,
    # so V(0) comes from o alone: vmax while o is unknown, its statistics once it is known
    m = FactoredModel(1, 0)
    start, goal = m.add_state([0], []), m.add_state([1], [])
    o = m.add_option(((0, 0, 1),), [])
    m.explore_count[start] = m.explore_count[goal] = 5
    paper = ValueIteration(gamma=0.9, rmax=1.0, m=10, n_explore=5, tol=1e-10, max_iters=5000)
    weak = ValueIteration(gamma=0.9, rmax=1.0, m=10, n_explore=5, tol=1e-10, max_iters=5000,
                          m_weak=30, weak_success=0.5)
    vmax = paper.vmax
    for k in range(10):  # 10 failures (dying), the evaluation runs among them failed too
        m.record_outcome(o, (), 0.0, True, evaluation=k % 3 == 0)
    assert paper.solve(m, None, True)[0][start] < 1e-6  # the paper: known, worthless
    assert weak.solve(m, None, True)[0][start] == pytest.approx(vmax)  # weak: still R-Max
    assert weak.solve(m, None, False)[0][start] < 1e-6  # evaluation planning: known at m
    for _ in range(3):  # the head learnt: its evaluation runs now succeed half the time or more
        m.record_outcome(o, ((0, 0, 1),), 0.0, False, evaluation=True)
    assert m.eval_success_rates()[o] == pytest.approx(3 / 7)
    assert weak.solve(m, None, True)[0][start] == pytest.approx(vmax)
    m.record_outcome(o, ((0, 0, 1),), 0.0, False, evaluation=True)
    assert m.eval_success_rates()[o] == pytest.approx(0.5)  # strong: its statistics count
    V = weak.solve(m, None, True)[0]
    np.testing.assert_allclose(V, paper.solve(m, None, True)[0])
    assert 0 < V[start] < vmax
    while m.tries[o] < 30:  # weak again, but out of tries: known either way
        m.record_outcome(o, (), 0.0, True, evaluation=True)
    np.testing.assert_allclose(weak.solve(m, None, True)[0], paper.solve(m, None, True)[0])
    with pytest.raises(ValueError, match="m_weak >= m"):
        ValueIteration(m=10, m_weak=5)


def test_a_written_off_weak_option_is_retried_after_a_rest_that_doubles():
    # o (state 0 -> 1) fails every run; back (1 -> 0) spends the planner's option runs elsewhere
    from daqn.planner.planner import RMaxPlanner
    from daqn.planner.strategies import RetryWeak
    from daqn.planner_report import planner_report

    def planner_with(weak):
        planner = RMaxPlanner(1, 0, m=10, n_explore=0, m_weak=30, strategies=PlannerStrategies(weak=weak))
        planner.observe_state([0], []), planner.observe_state([1], [])
        return planner, planner.model.add_option(((0, 0, 1),), []), planner.model.add_option(((0, 1, 0),), [])

    def fail(planner, o, runs):
        for k in range(runs):
            planner.record(planner.choice_for([0], [], o, evaluation=k % 2 == 0), 0.0, [0], [], terminal=False)

    def elsewhere(planner, back, runs):
        for _ in range(runs):
            planner.record(planner.choice_for([1], [], back), 0.0, [0], [], terminal=False)

    planner, o, back = planner_with(RetryWeak(rest=5, tries=10))
    vmax = planner.vi.vmax
    fail(planner, o, 30)
    assert planner.q_values([0], [])[o] < vmax  # written off at m_weak
    elsewhere(planner, back, 4)
    assert planner.q_values([0], [])[o] < vmax  # resting
    elsewhere(planner, back, 1)
    assert planner.q_values([0], [])[o] == pytest.approx(vmax)  # rested: 10 more tries
    (row,) = planner_report(planner)["weakest_options"]
    assert (row["option"], row["tries"], row["successes"], row["written_off_at"]) == (o, 30, 0, 40)
    fail(planner, o, 9)
    assert planner.q_values([0], [])[o] == pytest.approx(vmax)
    fail(planner, o, 1)
    assert planner.q_values([0], [])[o] < vmax
    elsewhere(planner, back, 9)
    assert planner.q_values([0], [])[o] < vmax  # the second rest is twice as long
    saved = planner.state_dict()
    elsewhere(planner, back, 1)
    assert planner.q_values([0], [])[o] == pytest.approx(vmax)
    # the retries and rests come back from a checkpoint, and an older one starts every rest at load
    again, _, _ = planner_with(RetryWeak(rest=5, tries=10))
    again.load_state_dict(saved)
    assert again.q_values([0], [])[o] < vmax
    elsewhere(again, back, 1)
    assert again.q_values([0], [])[o] == pytest.approx(vmax)
    del saved["weak_options"]
    older, _, _ = planner_with(RetryWeak(rest=5, tries=10))
    older.load_state_dict(saved)
    elsewhere(older, back, 4)
    assert older.q_values([0], [])[o] < vmax
    elsewhere(older, back, 1)
    assert older.q_values([0], [])[o] == pytest.approx(vmax)
    # written off for good: no rest brings it back
    paper, o, back = planner_with(PlannerStrategies().weak)
    fail(paper, o, 30)
    elsewhere(paper, back, 100)
    assert paper.q_values([0], [])[o] < vmax
    with pytest.raises(ValueError, match="rest >= 1"):
        RetryWeak(rest=0)


@pytest.mark.parametrize("diffs", [AbsoluteDiffs(), CountedDiffs((1,))], ids=["absolute", "counted"])
def test_checkpoint_roundtrip_keeps_structure_and_counts(diffs):
    rng = np.random.default_rng(2)
    m = random_model(rng, runs=100, diffs=diffs)
    m2 = FactoredModel.from_state_dict(m.state_dict(), diffs)
    assert m2.pair_state == m.pair_state and m2.entry_next == m.entry_next
    vi = ValueIteration(gamma=0.9, m=5, tol=1e-9, max_iters=3000)
    np.testing.assert_allclose(vi.solve(m2, None)[0], ValueIteration(gamma=0.9, m=5, tol=1e-9,
                                                                      max_iters=3000).solve(m, None)[0])
    assert m2.outcome_diff == m.outcome_diff and m2.tries.tolist() == m.tries.tolist()


def test_weak_option_settings_reach_the_planner_and_its_checkpoint_config():
    from daqn.planner.planner import RMaxPlanner

    planner = RMaxPlanner(1, 0, m=10, m_weak=30, weak_success=0.8)
    again = RMaxPlanner.from_config(planner.state_dict()["config"])  # how the report rebuilds a run's planner
    assert (again.vi.m_weak, again.vi.weak_success) == (30, 0.8)
    assert RMaxPlanner(1, 0, m=10).vi.m_weak == 10  # default: the paper


def test_pairs_are_found_by_state_and_option_and_older_per_pair_run_counts_are_ignored():
    m, o, here, there, goal = pooled_sector_model()
    for s in (here, there):
        assert (m.pair_state[m.pair_of(s, o)], m.pair_option[m.pair_of(s, o)]) == (s, o)
    with pytest.raises(KeyError):
        m.pair_of(goal, o)  # "sector 1 -> 3" does not apply in sector 3
    sd = m.state_dict()
    assert "pair_tries" not in sd
    sd["pair_tries"] = {(here, o): 2}  # the per-pair run counts of an older checkpoint
    restored = FactoredModel.from_state_dict(sd)
    vi = ValueIteration(gamma=0.9, rmax=1.0, m=10, n_explore=5, tol=1e-10, max_iters=5000)
    np.testing.assert_allclose(vi.solve(restored, None, True)[0], vi.solve(m, None, True)[0])


def test_the_report_rebuilds_a_planner_from_an_older_checkpoint_config():
    from daqn.planner.planner import RMaxPlanner

    planner = RMaxPlanner(1, 0, m=10, m_weak=30)
    config = {**planner.state_dict()["config"], "retired_switch": 2}  # a setting since removed
    with pytest.raises(TypeError):
        RMaxPlanner(**config)
    assert RMaxPlanner.from_config(config).config == planner.config


def test_agent_maps_joint_attribute_names_and_refuses_unknown_ones():
    from daqn.abstraction import AbstractionSpec, Attribute
    from daqn.agents.daqn_agent import joint_group
    from daqn.errors import ConfigError

    rooms_only = AbstractionSpec([Attribute("room", 4), Attribute("keys_held", 2)], [])
    with_sectors = AbstractionSpec([Attribute("keys_held", 2), Attribute("room", 4), Attribute("sector", 3)], [])
    assert joint_group(with_sectors, ["room", "sector"]) == [1, 2]
    assert joint_group(rooms_only, ["room", "sector"]) == [0]  # the default keeps what exists
    with pytest.raises(ConfigError, match="'place'.*room, keys_held"):
        joint_group(rooms_only, ["room", "place"])  # a name of one's own must exist


def locked_door_model():
    """Attributes (room, door): "room 0 -> 1" succeeded in all 20 runs with the door open and
    failed in all 10 with it shut (pooled: 2/3). Room 1 has a reward option worth 1 a run and
    every explore option is retired. Returns ``(model, go, open_, shut)``."""
    m = FactoredModel(2, 0)
    open_, shut, past = m.add_state([0, 1], []), m.add_state([0, 0], []), m.add_state([1, 1], [])
    m.add_state([1, 0], [])
    go, paid = m.add_option(((0, 0, 1),), []), m.add_option(((0, 1, 1),), [])  # paid: stays in room 1
    for _ in range(20):
        m.record_outcome(go, ((0, 0, 1),), 0.0, False, start=open_)
    for _ in range(10):
        m.record_outcome(go, (), 0.0, False, start=shut)
    for _ in range(10):
        m.record_outcome(paid, (), 1.0, False, start=past)
    for s in range(m.num_states):
        m.explore_count[s], m.alive[s] = 5, True
    return m, go, open_, shut


def test_per_state_outcomes_see_an_option_fail_where_it_always_failed():
    m, go, open_, shut = locked_door_model()
    kw = dict(gamma=0.9, rmax=1.0, m=10, n_explore=5, tol=1e-10, max_iters=5000)
    pooled = ValueIteration(**kw)
    local = ValueIteration(**kw, strategies=PlannerStrategies(outcomes=PerStateOutcomes(prior_weight=5.0)))
    Vp, Vl = pooled.solve(m, None, True)[0], local.solve(m, None, True)[0]
    assert Vp[shut] == pytest.approx(Vp[open_], rel=1e-9)  # pooled: the door makes no difference
    assert Vl[open_] > 0.95 * Vp[open_]  # open: 20 of 20 here
    # a failure stays put, so V = 0.9 p 10 / (1 - 0.9 (1 - p)): pooled p = 2/3, here (0 + 5 * 2/3) / 15
    for V, p in ((Vp, 2 / 3), (Vl, (5 * 2 / 3) / 15)):
        assert V[shut] == pytest.approx(0.9 * p * 10 / (1 - 0.9 * (1 - p)), rel=1e-6)
    assert local.reaches_optimism(m, shut) and pooled.reaches_optimism(m, shut)
    for _ in range(60):  # 70 failures here: (5 * 2/3) / 75 = 4.4% of moving on, below MIN_REACH
        m.record_outcome(go, (), 0.0, False, start=shut)
    assert local.solve(m, None, True)[0][shut] == pytest.approx(0.0, abs=1e-9)
    assert pooled.solve(m, None, True)[0][shut] > 0.5 * Vp[shut]


def test_per_state_outcome_counts_survive_a_checkpoint():
    m, go, open_, shut = locked_door_model()
    m2 = FactoredModel.from_state_dict(m.state_dict())
    assert m2.pair_tries.tolist() == m.pair_tries.tolist() and m2.entry_count.tolist() == m.entry_count.tolist()
    vi = ValueIteration(gamma=0.9, m=10, n_explore=5, tol=1e-10, max_iters=5000,
                        strategies=PlannerStrategies.named(outcomes="per_state"))
    np.testing.assert_allclose(vi.solve(m2, None)[0], vi.solve(m, None)[0])
    with pytest.raises(ValueError, match="prior_weight > 0"):
        PerStateOutcomes(prior_weight=0)


def test_planner_counts_each_run_for_its_start_state():
    from daqn.errors import ConfigError
    from daqn.planner.planner import RMaxPlanner

    planner = RMaxPlanner(2, 0, m=1, n_explore=0, strategies=PlannerStrategies.named(outcomes="per_state"))
    assert planner.vi.outcomes.prior_weight == 5.0 and planner.config["outcomes"] == "per_state"
    assert type(RMaxPlanner(2, 0).vi.outcomes) is PooledOutcomes  # default: the paper
    planner.observe_state([0, 1], [])
    go = planner.model.add_option(((0, 0, 1),), [])
    choice = planner.choice_for([0, 1], [], go)
    planner.record(choice, 0.0, [1, 1], [], terminal=False)
    m = planner.model
    assert m.pair_tries[m.pair_of(choice.start_index, go)] == 1 and m.entry_count.view().sum() == 1
    with pytest.raises(ConfigError, match="outcomes='nearby' is unknown"):
        PlannerStrategies.named(outcomes="nearby")


def test_evaluation_plans_over_tried_options_with_eval_options_tried():
    # the route start -> goal pays 1 at the end; its option has run twice (m = 10): evaluation
    # planning over known options has nothing to go on, over tried ones it takes the route
    from daqn.errors import ConfigError
    from daqn.planner.planner import RMaxPlanner

    plans = {name: RMaxPlanner(1, 0, m=10, n_explore=0, strategies=PlannerStrategies.named(eval_options=name))
             for name in ("known", "tried")}
    for planner in plans.values():
        planner.observe_state([0], [])
        go = planner.model.add_option(((0, 0, 1),), [])
        for _ in range(2):
            planner.record(planner.choice_for([0], [], go), 1.0, [1], [], terminal=True)
    assert plans["known"].q_values([0], [], evaluate=True) == {}  # falls back to exploring
    assert plans["tried"].q_values([0], [], evaluate=True) == {go: pytest.approx(1.0)}
    assert plans["known"].q_values([0], [], evaluate=False) == plans["tried"].q_values([0], [], evaluate=False)
    assert plans["tried"].vi.eval_min_tries == 1 and plans["known"].vi.eval_min_tries == 10
    with pytest.raises(ConfigError, match="eval_options='all' is unknown"):
        PlannerStrategies.named(eval_options="all")
    # a checkpoint's planner comes back with the strategies its config names
    clone = RMaxPlanner.from_config(plans["tried"].state_dict()["config"])
    assert type(clone.strategies.evaluation) is TriedOptions and clone.vi.eval_min_tries == 1


def test_the_presets_planner_strategies_follow_the_env_name():
    from daqn.presets import preset_config

    def strategies(preset, env):
        planner = preset_config(preset, env).agent.planner
        return planner.unseen_states, planner.outcomes, planner.eval_options, planner.weak_options, planner.option_diffs

    assert strategies("daqn", "toy_mr") == ("predicted", "per_state", "tried", "retry", "counted")
    assert strategies("daqn", "four_rooms") == ("stay", "pooled", "known", "retry", "absolute")
    assert strategies("daqn", "montezuma") == ("stay", "pooled", "known", "retry", "absolute")
    assert strategies("daqn_paper", "toy_mr") == ("stay", "pooled", "known", "write_off", "absolute")


@pytest.mark.parametrize("key", ["explore_scope", "outcomes", "unseen_states", "eval_options", "weak_options",
                                 "option_diffs"])
def test_every_strategy_name_comes_back_from_a_checkpoint(key):
    from daqn.planner.planner import RMaxPlanner
    from daqn.planner.strategies import STRATEGIES

    for name, cls in STRATEGIES[key].items():
        strategies = PlannerStrategies.named(**{key: name}, predicates=lambda a: np.zeros(1, bool))
        planner = RMaxPlanner(2, 1, joint_attributes=[[0]], strategies=strategies)
        clone = RMaxPlanner.from_config(planner.state_dict()["config"])
        assert planner.config[key] == name and clone.strategies.names() == planner.strategies.names()
        # two planners of one strategy set share no cache (the predicted states' search key)
        other = RMaxPlanner(2, 1, joint_attributes=[[0]], strategies=strategies)
        assert other.strategies.unseen is not planner.strategies.unseen
        assert other.strategies.budgets is not planner.strategies.budgets or not planner.strategies.budgets.shared
