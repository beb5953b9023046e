"""Tests of OptionReplayBuffer: exact frame stacks / next frames, MC returns, uniform draws, memory, memmap.

Frames are 2x2 uint8 images whose pixels encode (env, frame counter), so every sampled stack can
be checked exactly against an independent reference built from the generated streams.
"""
from __future__ import annotations

import importlib.util
import io
import random
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from daqn.agents.replay import OptionReplayBuffer, discounted_returns

SHAPE = (2, 2)
ROOT = Path(__file__).resolve().parents[1]


def frame(env: int, k: int) -> torch.Tensor:
    return torch.tensor([[env, k % 256], [k // 256, 7]], dtype=torch.uint8)


def frame_id(f: torch.Tensor) -> tuple[int, int]:
    return int(f[0, 0]), int(f[0, 1]) + 256 * int(f[1, 0])


def padded(history: list[int], fs: int) -> list[int]:
    last = history[-fs:]
    return [last[0]] * (fs - len(last)) + last


def make_streams(num_envs, T, fs, seed, p_done=0.08, p_opt_done=0.12, p_opt_trunc=0.08,
                 stacked_input=True, with_options=True):
    """Random option/episode streams. Returns (batch [B, T], reference dict keyed by (env, k_obs))."""
    rng = random.Random(seed)
    steps = [[] for _ in range(num_envs)]
    for env in range(num_envs):
        k = 0
        history = [k]
        option = rng.randrange(3)
        for t in range(T):
            obs_stack = padded(history, fs)
            k += 1
            history.append(k)
            next_stack = padded(history, fs)
            done = rng.random() < p_done
            terminated = done and rng.random() < 0.5
            opt_done = terminated or rng.random() < p_opt_done
            opt_trunc = (done and not terminated) or rng.random() < p_opt_trunc
            steps[env].append(dict(
                obs=obs_stack, next=next_stack, action=rng.randrange(18), option=option,
                option_reward=float(rng.randrange(3)), reward=float(rng.randrange(2)),
                done=done, terminated=terminated, truncated=done and not terminated,
                option_done=opt_done, option_truncated=opt_trunc,
            ))
            if opt_done or opt_trunc or done:
                option = rng.randrange(3)
            if done:
                k += 1
                history = [k]  # reset frame of the new episode

    def stack_tensor(env, ids):
        frames = torch.stack([frame(env, i) for i in ids])
        return frames if stacked_input else frames[-1]

    rows = []
    for env in range(num_envs):
        td = {
            "observation": torch.stack([stack_tensor(env, s["obs"]) for s in steps[env]]),
            "action": torch.tensor([s["action"] for s in steps[env]]),
            "next": {
                "observation": torch.stack([stack_tensor(env, s["next"]) for s in steps[env]]),
                **{key: torch.tensor([[s[key]] for s in steps[env]])
                   for key in ("reward", "done", "terminated", "truncated")},
            },
        }
        td["next"]["reward"] = td["next"]["reward"].float()
        if with_options:
            td["head"] = torch.tensor([s["option"] for s in steps[env]])
            for key in ("option_reward", "option_done", "option_truncated"):
                td["next"][key] = torch.tensor([[s[key]] for s in steps[env]])
            td["next"]["option_reward"] = td["next"]["option_reward"].float()
        rows.append(TensorDict(td, [T]))
    return torch.stack(rows), steps


def reference(steps, gamma, reward="option_reward", ends=("option_done", "option_truncated", "done")):
    """(env, newest obs frame) -> step dict with 'mc' for committed steps (direct sum, no recursion)."""
    ref = {}
    for env, seq in enumerate(steps):
        for t, s in enumerate(seq):
            end = next((j for j in range(t, len(seq)) if any(seq[j][e] for e in ends) or seq[j]["done"]), None)
            if end is None:
                continue  # option still running: pending, not committed
            mc = sum(gamma ** (j - t) * seq[j][reward] for j in range(t, end + 1))
            ref[(env, s["obs"][-1])] = dict(s, mc=mc)
    return ref


def check_sample(sample, ref, fs):
    """Assert every sampled row equals the reference step it decodes to; return the decoded ids."""
    obs = sample["observation"].reshape(sample.shape[0], fs, 4).tolist()  # 2x2 frames flattened
    nxt = sample["next", "observation"].reshape(sample.shape[0], fs, 4).tolist()
    cols = {k: sample[k].reshape(-1).tolist() for k in
            ("action", "mc_return", ("next", "done"), ("next", "terminated"), ("next", "reward"))}
    ids = set()
    for i in range(sample.shape[0]):
        decode = lambda f: (f[0], f[1] + 256 * f[2])  # noqa: E731
        env, k = decode(obs[i][-1])
        s = ref[(env, k)]
        assert [decode(f) for f in obs[i]] == [(env, j) for j in s["obs"][-fs:]]
        assert [decode(f) for f in nxt[i]] == [(env, j) for j in s["next"][-fs:]]
        assert cols["action"][i] == s["action"]
        assert cols[("next", "done")][i] == s["done"]
        assert cols[("next", "terminated")][i] == s["terminated"]
        assert cols[("next", "reward")][i] == s["reward"]
        assert cols["mc_return"][i] == pytest.approx(s["mc"], rel=1e-5, abs=1e-5)
        ids.add((env, k))
    return ids


@pytest.mark.parametrize("stacked_input", [True, False])
def test_two_interleaved_envs_stacks_next_frames_and_returns_exact(stacked_input):
    fs, gamma = 4, 0.9
    batch, steps = make_streams(2, 90, fs, seed=1, stacked_input=stacked_input)
    rb = OptionReplayBuffer(capacity=1000, obs_shape=SHAPE, frame_stack=fs, gamma=gamma,
                            num_envs=2, batch_size=256, seed=0)
    for start in range(0, 90, 30):  # consecutive batches continue the same streams
        rb.extend(batch[:, start:start + 30])
    ref = reference(steps, gamma)
    assert len(rb) == len(ref)
    assert len(rb) + rb.num_pending == 180
    seen = set()
    for _ in range(8):
        sample = rb.sample()
        assert sample["observation"].shape == (256, fs, *SHAPE)
        assert sample["head"].dtype == torch.int64
        seen |= check_sample(sample, ref, fs)
    assert len(seen) > 0.9 * len(ref)
    # episode starts really are padded by repeating the first frame
    starts = [k for k, s in ref.items() if len(set(s["obs"])) == 1]
    assert starts


def test_single_frame_buffer_next_frame_across_episode_end():
    batch, steps = make_streams(1, 40, 1, seed=3, p_done=0.2)
    rb = OptionReplayBuffer(capacity=100, obs_shape=SHAPE, frame_stack=1, gamma=0.99,
                            batch_size=128, seed=1)
    rb.extend(batch[0])  # [T] batch for a single env
    ref = reference(steps, 0.99)
    sample = rb.sample()
    assert sample["observation"].shape == (128, *SHAPE)
    check_sample(sample, ref, 1)


def _hand_batch():
    T = 5
    return TensorDict({
        "observation": torch.stack([frame(0, t) for t in range(T)]),
        "action": torch.arange(T),
        "head": torch.tensor([1, 1, 1, 2, 2]),
        "next": {
            "observation": torch.stack([frame(0, t + 1) for t in range(T)]),
            "option_reward": torch.tensor([[1.0], [0.0], [2.0], [0.0], [1.0]]),
            "option_done": torch.tensor([[False], [False], [True], [False], [False]]),
            "option_truncated": torch.tensor([[False], [False], [False], [False], [True]]),
            "reward": torch.zeros(T, 1),
            "done": torch.zeros(T, 1, dtype=torch.bool),
            "terminated": torch.zeros(T, 1, dtype=torch.bool),
            "truncated": torch.zeros(T, 1, dtype=torch.bool),
        },
    }, [T])


def test_mc_return_matches_hand_computation_with_truncated_option():
    rb = OptionReplayBuffer(capacity=50, obs_shape=SHAPE, gamma=0.5, batch_size=64, seed=0)
    batch = _hand_batch()
    first = batch[:2].clone()
    assert rb.extend(first).numel() == 0  # option 1 still running: pending
    assert len(rb) == 0 and rb.num_pending == 2
    first.apply_(lambda x: x.zero_())  # a collector reusing its output buffer must not corrupt pending
    assert rb.extend(batch[2:]).tolist() == [0, 1, 2, 3, 4]  # the storage rows written
    sample = rb.sample()
    got = {int(a): float(r) for a, r in zip(sample["action"], sample["mc_return"])}
    # option 1 (t=0..2, ends option_done): 1 + .5*(0 + .5*2) = 1.5, 0 + .5*2 = 1, 2
    # option 2 (t=3..4, truncated: the sum simply stops): 0 + .5*1 = .5, 1
    assert got == {0: 1.5, 1: 1.0, 2: 2.0, 3: 0.5, 4: 1.0}
    assert sorted(rb.heads_present().tolist()) == [1, 2]
    assert discounted_returns([1.0, 0.0, 2.0], 0.5) == [1.5, 1.0, 2.0]


def test_extra_keys_round_trip_and_steps_left_count_down_each_option_run():
    rb = OptionReplayBuffer(capacity=50, obs_shape=SHAPE, gamma=0.5, batch_size=64, seed=0,
                            extra_keys=("l1_state", ("next", "l1_state"), ("run_end", "l1_state"),
                                        "run_steps_left"))
    batch = _hand_batch()
    batch["l1_state"] = torch.tensor([7, 7, 7, 9, 9])
    batch["next", "l1_state"] = torch.tensor([[7], [7], [8], [9], [9]])
    rb.extend(batch[:2])  # the first run is split across two extends: its count still runs to 0
    rb.extend(batch[2:])
    def rows(buffer):
        sample = buffer.sample()
        assert sample["l1_state"].dtype == torch.int64
        return {int(a): (int(s), int(n), int(e), int(k)) for a, s, n, e, k in zip(
            sample["action"], sample["l1_state"], sample["next", "l1_state"], sample["run_end", "l1_state"],
            sample["run_steps_left"])}

    # run 1 = actions 0..2 (ends option_done in state 8), run 2 = actions 3..4 (ends truncated)
    expected = {0: (7, 7, 8, 2), 1: (7, 7, 8, 1), 2: (7, 8, 8, 0), 3: (9, 9, 9, 1), 4: (9, 9, 9, 0)}
    assert rows(rb) == expected
    other = OptionReplayBuffer(capacity=50, obs_shape=SHAPE, gamma=0.5, batch_size=64, seed=0)
    with pytest.raises(ValueError, match="extra_keys"):
        other.load_state_dict(rb.state_dict())  # a checkpoint with other columns
    again = OptionReplayBuffer(capacity=50, obs_shape=SHAPE, gamma=0.5, batch_size=64, seed=0,
                               extra_keys=[list(k) if isinstance(k, tuple) else k for k in rb.extra_keys])
    again.load_state_dict(rb.state_dict())  # the same keys as lists (Hydra, checkpoints) are the same columns
    assert rows(again) == expected
    with pytest.raises(ValueError, match="clash"):
        OptionReplayBuffer(capacity=10, obs_shape=SHAPE, extra_keys=("head",))
    with pytest.raises(ValueError, match="needs"):
        OptionReplayBuffer(capacity=10, obs_shape=SHAPE, extra_keys=(("run_end", "l1_state"),))
    with pytest.raises(ValueError, match="must be integer"):
        rb.extend(batch.set("l1_state", torch.ones(5)))


def test_uniform_draws_follow_the_options_share_of_transitions():
    T = 400
    option = torch.zeros(T, dtype=torch.int64)
    option[::40] = 3  # 10 rare transitions: 2.5% of the buffer, so of the draws (the paper's replay)
    rb = OptionReplayBuffer(capacity=T, obs_shape=SHAPE, batch_size=2000, seed=0)
    rb.extend(_stream_of_one_step_options(T, option))
    assert 0.01 < (rb.sample()["head"] == 3).float().mean().item() < 0.04


def _stream_of_one_step_options(T, option):
    return TensorDict({
        "observation": torch.stack([frame(0, t) for t in range(T)]),
        "action": torch.zeros(T, dtype=torch.int64),
        "head": option,
        "next": {
            "observation": torch.stack([frame(0, t + 1) for t in range(T)]),
            "option_reward": torch.zeros(T, 1),
            "option_done": torch.ones(T, 1, dtype=torch.bool),
            "option_truncated": torch.zeros(T, 1, dtype=torch.bool),
            "reward": torch.zeros(T, 1),
            "done": torch.zeros(T, 1, dtype=torch.bool),
        },
    }, [T])


def _load_benchmark():
    spec = importlib.util.spec_from_file_location("replay_memory", ROOT / "benchmarks" / "replay_memory.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_bytes_per_84x84_stack4_transition_at_most_7200():
    result = _load_benchmark().measure_replay_bytes(num=1500)
    assert result["stored_transitions"] == 1500
    assert result["replay_bytes_per_transition"] <= 7200
    # a naive buffer (stack + next stack) would need 8 frames per transition
    assert result["replay_bytes_per_transition"] < 2 * 84 * 84


def test_memmap_storage_writes_files_and_samples_like_memory(tmp_path):
    batch, steps = make_streams(2, 40, 4, seed=5)
    buffers = {}
    for kind in ("memory", "memmap"):
        rb = OptionReplayBuffer(capacity=200, obs_shape=SHAPE, frame_stack=4, num_envs=2,
                                storage=kind, scratch_dir=tmp_path / kind, batch_size=64, seed=7)
        rb.extend(batch)
        buffers[kind] = rb
    files = [p for p in (tmp_path / "memmap").rglob("*") if p.is_file()]
    assert any("frames" in str(p) for p in files) and any("transitions" in str(p) for p in files)
    a, b = buffers["memory"].sample(), buffers["memmap"].sample()
    assert (a["observation"] == b["observation"]).all()
    assert (a["next", "observation"] == b["next", "observation"]).all()
    assert torch.equal(a["mc_return"], b["mc_return"])
    check_sample(b, reference(steps, 0.99), 4)


@pytest.mark.parametrize("frame_capacity", [60, 9])
def test_ring_overwrite_never_returns_stale_frames(frame_capacity):
    fs = 4
    batch, steps = make_streams(2, 200, fs, seed=11, p_done=0.05)
    rb = OptionReplayBuffer(capacity=12, obs_shape=SHAPE, frame_stack=fs, num_envs=2, gamma=0.9,
                            batch_size=16, seed=2, frame_capacity=frame_capacity)
    ref = reference(steps, 0.9)
    failures = 0
    for start in range(0, 200, 3):
        rb.extend(batch[:, start:start + 3])
        if len(rb):
            try:
                sample = rb.sample()
            except RuntimeError as err:  # tiny frame ring: may hold no intact transition at all
                assert "no stored transition has all its frames intact" in str(err)
                failures += 1
                continue
            # only recent transitions survive the ring: newest obs frames are from the last ~30 steps
            newest = max(frame_id(o[-1])[1] for o in batch[0, start:start + 3]["observation"])
            env0 = [k for env, k in check_sample(sample, ref, fs) if env == 0]
            assert all(newest - k < 40 for k in env0)
    assert len(rb) == 12
    assert rb.frames.written > 3 * frame_capacity  # the frame ring wrapped several times
    if frame_capacity == 60:
        assert failures == 0
    else:
        assert 0 < failures < 60


def test_included_rows_open_the_batch_read_with_the_draw_and_lost_frames_are_redrawn():
    fs = 4
    batch, steps = make_streams(2, 90, fs, seed=5)
    rb = OptionReplayBuffer(capacity=1000, obs_shape=SHAPE, frame_stack=fs, gamma=0.9, num_envs=2,
                            batch_size=16, seed=3)
    rb.extend(batch)
    ref = reference(steps, 0.9)
    index = torch.tensor([3, 40, 3, 100, 7])
    state = rb.sampler.generator.get_state()
    out = rb.sample(16, include_index=index)
    assert torch.equal(out["index"][:5], index)
    check_sample(out, ref, fs)
    rb.sampler.generator.set_state(state)  # the same batch as from the rows read beforehand
    other = rb.sample(16, include=rb.intact_rows(index))
    assert all(torch.equal(out[k], other[k]) for k in other.keys(True, True))
    # a small frame ring: a row whose frames were overwritten is replaced by a uniform draw
    small = OptionReplayBuffer(capacity=100, obs_shape=SHAPE, frame_stack=fs, gamma=0.9, num_envs=2,
                               batch_size=8, seed=3, frame_capacity=60)
    for start in range(0, 90, 10):
        small.extend(batch[:, start:start + 10])
    _, intact = small.intact_rows(torch.arange(len(small)), with_mask=True)
    lost, kept = (~intact).nonzero()[0], intact.nonzero()[0]
    out = small.sample(8, include_index=torch.cat([kept, lost]))
    assert int(out["index"][0]) == int(kept) and int(out["index"][1]) != int(lost)
    assert bool(small.intact_rows(out["index"], with_mask=True)[1].all())
    with pytest.raises(ValueError, match="include or include_index"):
        rb.sample(16, include=rb.intact_rows(index), include_index=index)


def test_baseline_env_reward_episode_returns_without_option_key():
    batch, steps = make_streams(1, 80, 4, seed=2, p_done=0.1, with_options=False)
    assert sum(s["done"] for s in steps[0]) >= 3
    rb = OptionReplayBuffer(capacity=100, obs_shape=SHAPE, frame_stack=4, gamma=0.9, batch_size=128,
                            reward_key=("next", "reward"), done_key=("next", "terminated"),
                            end_keys=(("next", "done"),), seed=3)
    rb.extend(batch[0])
    ref = reference(steps, 0.9, reward="reward", ends=("done",))
    assert len(rb) == len(ref)
    sample = rb.sample()
    check_sample(sample, ref, 4)
    assert (sample["head"] == 0).all()
    assert torch.equal(sample["next", "option_done"], sample["next", "terminated"])


def test_state_dict_roundtrip_continues_streams_and_pending():
    batch, steps = make_streams(2, 60, 4, seed=17)
    a = OptionReplayBuffer(capacity=300, obs_shape=SHAPE, frame_stack=4, num_envs=2, seed=4)
    a.extend(batch[:, :30])
    b = OptionReplayBuffer(capacity=300, obs_shape=SHAPE, frame_stack=4, num_envs=2, seed=99)
    saved = io.BytesIO()
    torch.save(a.state_dict(), saved)  # checkpoints go through torch.save
    saved.seek(0)
    b.load_state_dict(torch.load(saved, weights_only=False))
    assert len(b) == len(a) and b.num_pending == a.num_pending
    for rb in (a, b):
        rb.extend(batch[:, 30:])
    sa, sb = a.sample(64), b.sample(64)
    assert (sa["observation"] == sb["observation"]).all() and torch.equal(sa["mc_return"], sb["mc_return"])
    check_sample(sb, reference(steps, 0.99), 4)
    assert b.nbytes() == a.nbytes() > 0
    c = OptionReplayBuffer(capacity=301, obs_shape=SHAPE, frame_stack=4, num_envs=2)
    with pytest.raises(ValueError, match="capacity"):
        c.load_state_dict(a.state_dict())


def test_a_checkpoint_with_the_old_option_column_loads_as_head():
    """Before 2026-12-18 the head column was stored as "option": such a replay state still loads."""
    batch, steps = make_streams(2, 60, 4, seed=5)
    a = OptionReplayBuffer(capacity=300, obs_shape=SHAPE, frame_stack=4, num_envs=2, seed=4)
    a.extend(batch[:, :30])
    state = a.state_dict()
    storage = state["transitions"]["_storage"]
    old_rows = TensorDict().load_state_dict(storage["_storage"], strict=False).rename_key_("head", "option").state_dict()
    old = {**state, "transitions": {**state["transitions"], "_storage": {**storage, "_storage": old_rows}},
           "pending": [[{("option" if k == "head" else k): v for k, v in c.items()} for c in chunks]
                       for chunks in state["pending"]]}
    assert "head" not in old_rows and any("option" in c for chunks in old["pending"] for c in chunks)
    b = OptionReplayBuffer(capacity=300, obs_shape=SHAPE, frame_stack=4, num_envs=2, seed=99)
    b.load_state_dict(old)
    for rb in (a, b):
        rb.extend(batch[:, 30:])  # the pending runs commit with their heads
    assert torch.equal(a.column("head"), b.column("head"))
    check_sample(b.sample(64), reference(steps, 0.99), 4)


def test_bad_input_errors_name_the_problem():
    rb = OptionReplayBuffer(capacity=10, obs_shape=(3, 3), num_envs=2)
    batch, _ = make_streams(2, 4, 1, seed=0)
    with pytest.raises(ValueError, match="per-step shape"):
        rb.extend(batch)
    with pytest.raises(ValueError, match="num_envs=2"):
        rb.extend(batch[0])
    one_hot = batch.clone()
    one_hot["action"] = torch.zeros(2, 4, 18)
    with pytest.raises(ValueError, match="'action' has shape"):
        OptionReplayBuffer(capacity=10, obs_shape=SHAPE, num_envs=2).extend(one_hot)
    with pytest.raises(RuntimeError, match="no committed"):
        rb.sample()
    with pytest.raises(ValueError, match="scratch_dir"):
        OptionReplayBuffer(capacity=10, storage="memmap")
