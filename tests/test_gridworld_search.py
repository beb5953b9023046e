"""Breadth-first search over the true state: the project's maps are solvable the intended way,
and the original DAQN maps give the facts of their README."""
from collections import deque
from pathlib import Path

import pytest

from daqn.envs.gridworld import GridWorldEnv, default_map

ORIGINAL = Path(__file__).resolve().parents[2] / "shared" / "reference" / "original-daqn-maps"
needs_original = pytest.mark.skipif(not ORIGINAL.is_dir(), reason="original DAQN maps not available")


def search(env):
    """BFS with one life: state = (room, x, y, keys held, collected mask, opened mask).

    Returns (shortest solution length or None, its final core state, rooms reached, opened masks seen).
    """
    start = tuple(env.start_state())[:9]
    dist = {start[:6]: 0}
    queue = deque([start])
    rooms, opened_seen, best = set(), set(), (None, None)
    successor = env.successor
    while queue:
        state = queue.popleft()
        d = dist[state[:6]]
        rooms.add(state[0])
        opened_seen.add(state[5])
        for action in (0, 1, 2, 3):
            nxt, reward, terminated = successor(state, action)
            key = nxt[:6]
            if key in dist:
                continue
            dist[key] = d + 1
            if reward > 0 and best[0] is None:
                best = (d + 1, nxt)
            if not terminated:
                queue.append(nxt)
    return best[0], best[1], rooms, opened_seen


def without_keys(tmp_path, keep=()):
    """Copy of the project's Toy MR with all keys but those at indices ``keep`` turned to floor."""
    env = GridWorldEnv(default_map("toy_mr.txt"))
    blocks = Path(env.map_file).read_text().strip().split("\n\n")
    out = []
    for r, block in enumerate(blocks):
        lines = block.split("\n")
        for k, (room, x, y) in enumerate(env.keys):
            if room == r and k not in keep:
                row = list(lines[1 + y])
                row[x] = "0"
                lines[1 + y] = "".join(row)
        out.append("\n".join(lines))
    path = tmp_path / "toy_mr_nokeys.txt"
    path.write_text("\n\n".join(out) + "\n")
    return GridWorldEnv(path)


@pytest.fixture(scope="module")
def toy_mr():
    env = GridWorldEnv(default_map("toy_mr.txt"), default_map("toy_mr_abs.txt"))
    return env, search(env)


def test_toy_mr_every_room_reachable_and_solvable_in_a_few_hundred_steps(toy_mr):
    env, (length, final, rooms, _) = toy_mr
    assert rooms | {env.goal_room} == set(range(env.num_rooms))
    assert length is not None and 100 <= length <= 400


def test_toy_mr_solution_fetches_keys_and_opens_doors(toy_mr):
    env, (length, final, _, _) = toy_mr
    collected, opened = final[4], final[5]
    assert bin(opened).count("1") >= 2 and bin(collected).count("1") >= bin(opened).count("1")
    # keys lie in rooms without doors: every key must be carried to a door elsewhere (backtracking)
    assert not {r for r, _, _ in env.keys} & {r for r, _, _ in env.doors}


def test_toy_mr_unsolvable_without_keys_and_no_door_opens(tmp_path):
    env = without_keys(tmp_path)
    assert env.keys == []
    length, _, rooms, opened_seen = search(env)
    assert length is None and opened_seen == {0}
    assert len(rooms) < env.num_rooms - 1


def test_toy_mr_needs_more_than_one_key(tmp_path):
    full = GridWorldEnv(default_map("toy_mr.txt"))
    for k in range(len(full.keys)):
        length, _, _, _ = search(without_keys(tmp_path, keep=(k,)))
        assert length is None, f"solvable with key {k} alone"


def test_toy_mr_sectors_are_finer_on_tight_ropes(toy_mr):
    env, _ = toy_mr
    counts = env.num_sectors_per_room
    assert min(counts) >= 1 and max(counts) <= 9
    trap_share = [float((room.cells == 4).sum()) / room.cells.size for room in env.grid_map.rooms]
    ropes = [c for c, share in zip(counts, trap_share) if share > 0.3]
    others = [c for c, share in zip(counts, trap_share) if share == 0]
    assert ropes and sum(ropes) / len(ropes) > sum(others) / len(others) + 1


def test_four_rooms_solvable():
    env = GridWorldEnv(default_map("four_rooms.txt"))
    length, final, rooms, _ = search(env)
    assert length is not None and 50 <= length <= 300
    assert final[4] == 1 and final[5] == 1  # the key was fetched and the door opened
    assert rooms | {env.goal_room} == set(range(4))


def test_bfs_path_replays_through_step():
    """The search model and env.step agree: replaying a greedy BFS path reaches the goal."""
    env = GridWorldEnv(default_map("four_rooms.txt"))
    start = tuple(env.start_state())[:9]
    parent = {start[:6]: None}
    queue, goal = deque([start]), None
    while queue and goal is None:
        state = queue.popleft()
        for action in range(4):
            nxt, reward, terminated = env.successor(state, action)
            if nxt[:6] in parent:
                continue
            parent[nxt[:6]] = (state[:6], action)
            if reward > 0:
                goal = nxt[:6]
                break
            if not terminated:
                queue.append(nxt)
    actions, node = [], goal
    while parent[node] is not None:
        node, action = parent[node]
        actions.append(action)
    env.reset(seed=0)
    total, terminated = 0.0, False
    for action in reversed(actions):
        assert not terminated
        _, reward, terminated, _, _ = env.step(action)
        total += reward
    assert terminated and total == 1.0


@needs_original
def test_original_toy_mr_facts():
    env = GridWorldEnv(ORIGINAL / "full_mr_map.txt", ORIGINAL / "full_mr_map_abs.txt")
    length, final, rooms, _ = search(env)
    assert len(rooms - {env.goal_room}) == 23
    assert length == 232
    assert bin(final[5]).count("1") == 3
    assert sum(env.num_sectors_per_room) == 64


@needs_original
def test_original_four_rooms_facts():
    length, _, _, _ = search(GridWorldEnv(ORIGINAL / "four_rooms.txt"))
    assert length == 128
