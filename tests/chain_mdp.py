"""A hand-made abstract MDP for planner tests (pure python): rooms in a chain, a key two rooms
back from a locked door, the goal in the last room. Its true state IS the abstract state.

Attributes: [room, keys_held, key_collected, door_open]. Predicates:
[in key room with the key still there, in the door room with the door locked].
Actions: 0 = stay, 1 = left, 2 = right, 3 = pick up, 4 = unlock.
"""
from __future__ import annotations

ROOMS, KEY_ROOM, DOOR_ROOM, START_ROOM = 5, 1, 3, 2
NUM_ACTIONS = 5


def predicates(s) -> tuple:
    room, _, collected, door = (int(v) for v in s)
    return (room == KEY_ROOM and not collected, room == DOOR_ROOM and not door)


def start_state() -> tuple:
    return (START_ROOM, 0, 0, 0)


def step_action(s, a: int) -> tuple:
    """Deterministic true dynamics; an impossible action leaves the state unchanged."""
    room, held, collected, door = (int(v) for v in s)
    if a == 1 and room > 0:
        room -= 1
    elif a == 2 and room < ROOMS - 1 and (room != DOOR_ROOM or door):
        room += 1
    elif a == 3 and room == KEY_ROOM and not collected:
        held, collected = held + 1, 1
    elif a == 4 and room == DOOR_ROOM and held and not door:
        held, door = held - 1, 1
    return (room, held, collected, door)


def is_goal(s) -> bool:
    return int(s[0]) == ROOMS - 1


def reachable_states() -> set:
    """Every abstract state reachable from the start (search over the true dynamics)."""
    seen, todo = {start_state()}, [start_state()]
    while todo:
        s = todo.pop()
        if is_goal(s):
            continue
        for a in range(NUM_ACTIONS):
            n = step_action(s, a)
            if n not in seen:
                seen.add(n)
                todo.append(n)
    return seen


def scripted_action(s, goal, rng) -> int:
    """Perfect deterministic L0: the action reaching ``goal`` if one does, else random (explore)."""
    if goal is not None and int(goal[0]) >= 0:
        for a in range(NUM_ACTIONS):
            if step_action(s, a) == tuple(int(v) for v in goal):
                return a
        return 0  # no such action: stay until the step cap
    return int(rng.integers(NUM_ACTIONS))


