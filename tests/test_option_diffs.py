"""option_diffs: a counter's change as an amount (daqn/planner/diffs.py) against the paper's values."""
import pytest

from daqn.planner.planner import RMaxPlanner
from daqn.planner.strategies import PlannerStrategies

# attributes (room, keys_held, door); the door is in room 0 and leads to room 1
AT_DOOR_ONE_KEY, AT_DOOR_TWO_KEYS = (0, 1, 0), (0, 2, 0)


def door_planner(option_diffs: str) -> RMaxPlanner:
    """A planner that has seen the door opened holding one key, and has reached it holding two."""
    planner = RMaxPlanner(3, 0, m=1, n_explore=0, joint_attributes=[[0]], counted_attributes=[1],
                          strategies=PlannerStrategies.named(option_diffs=option_diffs))
    planner.observe_state(AT_DOOR_TWO_KEYS, [])
    choice = planner.choice_for(AT_DOOR_ONE_KEY, [], -1)  # an explore run opens the door
    planner.record(choice, 0.0, (1, 0, 1), [], terminal=False)
    return planner


def test_an_option_that_spends_a_key_applies_holding_more_keys_only_when_counted():
    paper, counted = door_planner("absolute"), door_planner("counted")
    for planner in (paper, counted):
        assert planner.model.num_options == 1
    door = 0
    two = counted.model.state_index[AT_DOOR_TWO_KEYS]
    assert counted.model.applicable_options(two) == [door]
    assert counted.model.goal_of(two, door) == (1, 1, 1)  # through the door with a key left
    assert paper.model.applicable_options(paper.model.state_index[AT_DOOR_TWO_KEYS]) == []
    # a run holding two keys that realises 2 -> 1 is the same option's success: no new option
    result = counted.record(counted.choice_for(AT_DOOR_TWO_KEYS, [], door), 0.0, (1, 1, 1), [], terminal=False)
    assert result["success"] and not result["new_option"] and counted.model.successes[door] == 1
    assert counted.model.option_diff[door] == ((0, 0, 1), (1, 1, 0), (2, 0, 1))


@pytest.mark.parametrize("option_diffs, shared", [("absolute", False), ("counted", True)])
def test_shared_budgets_see_a_counted_attribute_as_none_or_some(option_diffs, shared):
    planner = RMaxPlanner(3, 0, m=1, n_explore=5, joint_attributes=[[0]], counted_attributes=[1],
                          strategies=PlannerStrategies.named(explore_scope="local", option_diffs=option_diffs))
    at_door_no_key = (0, 0, 0)
    for state in (AT_DOOR_TWO_KEYS, at_door_no_key):
        planner.observe_state(state, [])
    planner.record(planner.choice_for(AT_DOOR_ONE_KEY, [], -1), 0.0, (1, 0, 1), [], terminal=False)
    index = planner.model.state_index
    groups = planner.strategies.budgets.groups(planner.model)
    assert (groups[index[AT_DOOR_TWO_KEYS]] == groups[index[AT_DOOR_ONE_KEY]]) == shared
    assert groups[index[at_door_no_key]] != groups[index[AT_DOOR_ONE_KEY]]


def test_counted_diffs_come_back_from_a_checkpoint_with_their_counters():
    planner = door_planner("counted")
    clone = RMaxPlanner.from_config(planner.state_dict()["config"])
    clone.load_state_dict(planner.state_dict())
    assert clone.config["counted_attributes"] == [1] and clone.strategies.diffs.counters == (1,)
    assert clone.model.applicable_options(clone.model.state_index[AT_DOOR_TWO_KEYS]) == [0]


def test_a_counted_attribute_must_be_outside_the_location():
    with pytest.raises(ValueError, match="counted attributes"):
        RMaxPlanner(3, 0, joint_attributes=[[0, 1]], counted_attributes=[1])
    with pytest.raises(ValueError, match="counted attributes"):
        RMaxPlanner(3, 0, counted_attributes=[3])


def test_the_grid_worlds_count_their_keys_held_and_the_agent_passes_it_to_the_planner():
    from daqn.agents.daqn_agent import make_planner
    from daqn.envs import make_env
    from daqn.presets import preset_config

    env = make_env("toy_mr", seed=0)
    spec = env.abstraction
    assert spec.counters == [spec.index("keys_held")]
    cfg = preset_config("daqn", "toy_mr").agent
    planner = make_planner(spec, cfg.planner, cfg.network.head_capacity, 0, env.projection)
    assert planner.config["counted_attributes"] == spec.counters
    assert planner.strategies.diffs.name == cfg.planner.option_diffs
    env.close()
