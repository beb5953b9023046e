"""Replay checkpoints hold the data, not the preallocated capacity, and resume the buffer exactly.

``OptionReplayBuffer.state_dict`` saves the committed transition rows and the written frame-ring
slots only (everything once a ring has wrapped). A loaded buffer must be the same buffer: the
same draws from the same RNG state, the same write cursor, the same frames, and it must go on
identically when more data comes. Checkpoints written before the trimming (every row and slot)
must still load.
"""
from __future__ import annotations

import io
import sys
from pathlib import Path

import pytest
import torch

from torchrl.data import TensorDictReplayBuffer

from daqn.agents.replay import OptionReplayBuffer

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_replay import SHAPE, check_sample, make_streams, reference  # noqa: E402

FS = 4


def saved(state) -> tuple[dict, int]:
    """``state`` through torch.save / torch.load (as checkpoints go) and its size in bytes."""
    buf = io.BytesIO()
    torch.save(state, buf)
    size = buf.tell()
    buf.seek(0)
    return torch.load(buf, weights_only=False), size


def old_format_state(rb: OptionReplayBuffer) -> dict:
    """The state dict as written before the trimming: every preallocated row and slot."""
    frames = rb.frames._data
    return {
        "transitions": TensorDictReplayBuffer.state_dict(rb),  # untrimmed storage
        "frames": {"written": rb.frames.written, "pixels": frames["pixels"].clone(),
                   "prev_delta": frames["prev_delta"].clone()},
        "last_serial": list(rb.codec.last_serial),
        "pending": [[dict(chunk) for chunk in chunks] for chunks in rb.codec.pending],
        "config": {"capacity": rb.capacity, "obs_shape": rb.obs_shape, "frame_stack": rb.frame_stack,
                   "num_envs": rb.num_envs, "frame_capacity": rb.frames.capacity,
                   "extra_keys": list(rb.extra_keys)},
    }


def fill(rb: OptionReplayBuffer, batch, start: int, stop: int, chunk: int = 10) -> None:
    """Extend ``rb`` with steps ``start .. stop - 1`` of ``batch`` [B, T] a chunk at a time (a
    write may not exceed the frame ring)."""
    for t in range(start, stop, chunk):
        rb.extend(batch[:, t:min(t + chunk, stop)])


def make(seed=4, **kw) -> OptionReplayBuffer:
    args = dict(capacity=400, obs_shape=SHAPE, frame_stack=FS, num_envs=2, gamma=0.9, batch_size=48,
                seed=seed)
    return OptionReplayBuffer(**{**args, **kw})


def assert_same_buffer(a: OptionReplayBuffer, b: OptionReplayBuffer) -> None:
    assert len(a) == len(b) and a.num_pending == b.num_pending
    assert a.state_dict()["transitions"]["_writer"] == b.state_dict()["transitions"]["_writer"]  # write cursor, count
    assert torch.equal(a.storage[: len(a)]["obs_serial"], b.storage[: len(b)]["obs_serial"])
    assert (a.storage[: len(a)] == b.storage[: len(b)]).all()
    fa, fb = a.frames.state_dict(), b.frames.state_dict()
    assert fa["written"] == fb["written"]
    assert torch.equal(fa["pixels"], fb["pixels"]) and torch.equal(fa["prev_delta"], fb["prev_delta"])


def assert_same_draws(a: OptionReplayBuffer, b: OptionReplayBuffer, ref, draws: int = 5) -> None:
    for i in range(draws):
        torch.manual_seed(100 + i)  # the global RNG too, for buffers without a seed
        sa = a.sample()
        torch.manual_seed(100 + i)
        sb = b.sample()
        assert set(sa.keys(True, True)) == set(sb.keys(True, True))
        assert (sa == sb).all(), f"draw {i} differs after the load"
        check_sample(sb, ref, FS)


# buffer arguments, steps before the checkpoint; with the tiny frame ring many draws are stale
# and sample() falls back to drawing among the intact rows (from the buffer's generator too)
CASES = {
    "partly filled": dict(kw={}, steps=150),  # ~230 rows of 400: neither ring has wrapped
    "wrapped": dict(kw=dict(capacity=64), steps=300),  # both rings wrapped several times
    "tiny frame ring": dict(kw=dict(capacity=64, frame_capacity=20), steps=300),  # stale draws
}


@pytest.mark.parametrize("seed", [4, None])
@pytest.mark.parametrize("case", list(CASES))
def test_round_trip_draws_and_continues_like_the_original(case, seed):
    kw, steps = CASES[case]["kw"], CASES[case]["steps"]
    batch, stream = make_streams(2, steps + 90, FS, seed=23, p_done=0.05)
    ref = reference(stream, 0.9)
    a = make(seed=seed, **kw)
    fill(a, batch, 0, steps)
    if case != "partly filled":
        assert len(a) == a.capacity and a.frames.written > 2 * a.frames.capacity
    else:
        assert 100 < len(a) < a.capacity and a.frames.written < a.frames.capacity
    state, _ = saved(a.state_dict())
    # another seed: the checkpoint's generator state wins (without one, both draw from torch's)
    b = make(seed=None if seed is None else 99, **kw)
    other, _ = make_streams(2, 250, FS, seed=5, p_done=0.05)
    fill(b, other, 0, 250)  # nothing of what b held before is kept (nor mixed in)
    b.load_state_dict(state)
    assert_same_buffer(a, b)
    assert_same_draws(a, b, ref)
    for start in range(steps, steps + 90, 30):  # more data after the load: the same buffer still
        for rb in (a, b):
            fill(rb, batch, start, start + 30)
        assert_same_buffer(a, b)
        assert_same_draws(a, b, ref, draws=2)


def test_state_grows_with_the_data_not_the_capacity_and_nbytes_counts_it():
    batch, _ = make_streams(2, 150, FS, seed=23, p_done=0.05)
    small, big = make(capacity=400), make(capacity=40_000)
    sizes = {}
    for rb in (small, big):
        rb.extend(batch)
        state, sizes[rb.capacity] = saved(rb.state_dict())
        assert state["frames"]["pixels"].shape[0] == rb.frames.written < rb.frames.capacity
        assert state["transition_rows"] == len(rb) < rb.capacity
        assert abs(rb.nbytes() - sizes[rb.capacity]) < 40_000  # the tensors saved, + pickling's share
    assert sizes[40_000] == pytest.approx(sizes[400], abs=2_000)
    empty = make(capacity=40_000)
    state, size = saved(empty.state_dict())
    assert size < 20_000 and empty.nbytes() == 0
    restored = make(capacity=40_000)
    restored.load_state_dict(state)
    assert len(restored) == 0 and restored.frames.written == 0


@pytest.mark.parametrize("wrapped", [False, True])
def test_checkpoints_of_the_untrimmed_format_still_load(wrapped):
    steps = 300 if wrapped else 150
    batch, stream = make_streams(2, steps + 30, FS, seed=23, p_done=0.05)
    a = make(capacity=64 if wrapped else 400)
    fill(a, batch, 0, steps)
    old, _ = saved(old_format_state(a))
    old["config"]["sampler"] = "uniform"  # named by checkpoints of the sampler switch: ignored
    assert old["frames"]["pixels"].shape[0] == a.frames.capacity
    b = make(seed=99, capacity=a.capacity)
    b.load_state_dict(old)
    assert_same_buffer(a, b)
    assert_same_draws(a, b, reference(stream, 0.9))
    for rb in (a, b):
        fill(rb, batch, steps, steps + 30)
    assert_same_buffer(a, b)
    with pytest.raises(ValueError, match="frame shape"):
        bad = old_format_state(a)
        bad["frames"]["pixels"] = bad["frames"]["pixels"][:-1]
        make(capacity=a.capacity).load_state_dict(bad)


def test_memmap_buffer_round_trip(tmp_path):
    batch, stream = make_streams(2, 180, FS, seed=23, p_done=0.05)
    a = make(storage="memmap", scratch_dir=tmp_path / "a")
    a.extend(batch[:, :150])
    state, size = saved(a.state_dict())
    assert size < 100_000  # the rows and slots written, not the memmap files
    b = make(storage="memmap", scratch_dir=tmp_path / "b")
    with pytest.warns(UserWarning):  # TorchRL: loading onto a not yet allocated memmap storage
        b.load_state_dict(state)
    assert_same_buffer(a, b)
    assert_same_draws(a, b, reference(stream, 0.9))
    for rb in (a, b):
        rb.extend(batch[:, 150:])
    assert_same_buffer(a, b)


def test_toy_mr_agent_checkpoint_after_3k_frames_is_a_few_mb():
    """Toy MR at the default 1M-transition replay: the checkpoint used to hold ~780 MB of empty
    preallocated replay (and, over ``checkpoint.replay_max_bytes``, was saved without it)."""
    from cli import build_agent

    torch.manual_seed(0)
    cfg, env, _, agent = build_agent("env=toy_mr", "agent.learner.learning_starts=1000000")
    try:
        assert agent.replay.capacity == 1_000_000
        collector = agent.make_collector(env, 1000, 3000)
        for batch in collector:
            agent.observe(batch)
        collector.shutdown()
        rb = agent.replay
        assert len(rb) + rb.num_pending == 3000
        state = agent.state_dict(replay_max_bytes=cfg.checkpoint.replay_max_bytes)
        assert "replay" in state  # nbytes counts the data saved: well under the limit
        replay_state, replay_size = saved(state["replay"])
        _, size = saved(state)
        assert replay_size < 4 * 2**20 and size < 8 * 2**20, (replay_size, size)
        assert abs(rb.nbytes() - replay_size) < 0.1 * replay_size
        cfg, env2, _, resumed = build_agent("env=toy_mr", "agent.learner.learning_starts=1000000")
        resumed.load_state_dict(state)
        assert_same_buffer(rb, resumed.replay)
        env2.close()
    finally:
        env.close()
