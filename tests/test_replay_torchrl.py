"""OptionReplayBuffer as a TorchRL replay buffer: its stock API (add, extend from a stock Collector,
iteration, appended transforms, dumps / loads), TorchRL's own ``sample`` path equal to the direct
draw, float observations, and the agent's pieces in a plain TorchRL training loop."""
from __future__ import annotations

import sys
import warnings
from pathlib import Path

import pytest
import torch
from torchrl.collectors import Collector
from torchrl.data import ReplayBuffer
from torchrl.envs import Transform

from daqn import fast_paths
from daqn.agents.replay import OptionReplayBuffer

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_replay import SHAPE, check_sample, make_streams, reference  # noqa: E402
from test_stock_collector import RoomBands  # noqa: E402

FS = 2


def filled(seed=0, **kw):
    batch, steps = make_streams(2, 60, FS, seed=seed)
    rb = OptionReplayBuffer(**{**dict(capacity=500, obs_shape=SHAPE, frame_stack=FS, num_envs=2, gamma=0.9,
                                      batch_size=16, seed=seed), **kw})
    rb.extend(batch)
    return rb, reference(steps, 0.9)


def test_it_is_a_torchrl_buffer_whose_stock_sample_equals_the_direct_draw(monkeypatch):
    rb, ref = filled()
    assert isinstance(rb, ReplayBuffer) and len(rb) > 16
    monkeypatch.setattr(fast_paths, "ENABLED", True)
    direct = [rb.sample() for _ in range(3)]
    rb, _ = filled()
    monkeypatch.setattr(fast_paths, "ENABLED", False)
    stock = [rb.sample() for _ in range(3)]  # TorchRL's sample: sampler, storage, transform, index
    sample, info = rb.sample(return_info=True)
    assert torch.equal(sample["index"], info["index"].to(torch.int64))
    for a, b in zip(direct, stock, strict=True):
        assert set(a.keys(True, True)) == set(b.keys(True, True))
        for key in a.keys(True, True):
            assert torch.equal(a[key], b[key].to(a[key].dtype)), key
        check_sample(b, ref, FS)


def test_add_iter_and_an_appended_transform():
    batch, steps = make_streams(1, 40, FS, seed=3)
    rb = OptionReplayBuffer(capacity=100, obs_shape=SHAPE, frame_stack=FS, gamma=0.9, batch_size=4, seed=0)
    for t in range(40):
        rb.add(batch[0, t])  # one step at a time, held until its option run ends
    assert len(rb) + rb.num_pending == 40 and len(rb) > 4

    class Double(Transform):
        def forward(self, td):
            return td.set("mc_return", 2 * td["mc_return"])

    ref = reference(steps, 0.9)
    plain = next(iter(rb))
    assert plain.shape == (4,)
    check_sample(plain, ref, FS)
    rb.append_transform(Double())
    doubled = rb.sample()
    decoded = [ref[(0, int(o[-1, 0, 1]))]["mc"] for o in doubled["observation"]]
    assert doubled["mc_return"].reshape(-1).tolist() == pytest.approx([2 * m for m in decoded], abs=1e-5)


def test_dumps_and_loads_restore_rows_frames_pending_runs_and_draws(tmp_path):
    rb, ref = filled()
    assert rb.num_pending > 0
    rb.dumps(tmp_path / "rb")
    copy = OptionReplayBuffer(capacity=500, obs_shape=SHAPE, frame_stack=FS, num_envs=2, gamma=0.9,
                              batch_size=16, seed=99)
    copy.loads(tmp_path / "rb")
    assert (len(copy), copy.num_pending, copy.frames.written) == (len(rb), rb.num_pending, rb.frames.written)
    a, b = rb.sample(), copy.sample()
    assert torch.equal(a["observation"], b["observation"]) and torch.equal(a["mc_return"], b["mc_return"])
    more, _ = make_streams(2, 20, FS, seed=5)  # pending runs continue where they stopped
    assert torch.equal(rb.extend(more), copy.extend(more))


def test_float_observations_are_stored_as_float_and_other_dtypes_refused():
    batch, steps = make_streams(2, 30, FS, seed=2)
    batch = batch.clone()
    batch["observation"], batch["next", "observation"] = (batch["observation"].float() / 2,
                                                          batch["next", "observation"].float() / 2)
    rb = OptionReplayBuffer(capacity=100, obs_shape=SHAPE, frame_stack=FS, num_envs=2, batch_size=8,
                            obs_dtype=torch.float32, seed=0)
    rb.extend(batch)
    sample = rb.sample()
    assert sample["observation"].dtype == torch.float32
    check_sample(sample.set("observation", (sample["observation"] * 2).to(torch.uint8))
                 .set(("next", "observation"), (sample["next", "observation"] * 2).to(torch.uint8)),
                 reference(steps, 0.99), FS)
    with pytest.raises(TypeError, match="must be torch.uint8 \\(the buffer's obs_dtype\\), got torch.float32"):
        OptionReplayBuffer(capacity=100, obs_shape=SHAPE, frame_stack=FS, num_envs=2).extend(batch)
    with pytest.raises(TypeError, match="obs_dtype must be uint8, bool or a float dtype"):
        OptionReplayBuffer(capacity=100, obs_shape=SHAPE, obs_dtype=torch.int64)


def test_the_agent_trains_in_a_plain_torchrl_loop():
    """Stock Collector on agent.policy, agent.replay.extend, agent.loss on agent.replay.sample(32)."""
    import daqn
    from daqn.envs import make_env

    torch.manual_seed(0)
    env = make_env("four_rooms", seed=0, step_cap=50, abstraction=RoomBands)  # options within a few steps
    agent = daqn.make_agent(env, env_name="four_rooms", seed=0)
    optimizer = torch.optim.Adam(agent.loss.parameters(), lr=1e-3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        collector = Collector(env, agent.policy, frames_per_batch=100, total_frames=1500)
    losses = []
    for batch in collector:
        agent.recorder(batch)  # the policy hands L1 the runs it closes, the recorder those ending an episode
        agent.replay.extend(batch)
        if len(agent.replay) >= 200:
            sample = agent.replay.sample(32)
            loss = agent.loss(sample)["loss"]
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            losses.append(loss.item())
    collector.shutdown()
    assert len(agent.replay) + agent.replay.num_pending == 1500  # every step stored once
    assert agent.recorder.option_runs == agent.planner.option_runs > 0 and agent.stats()["l1_options"] >= 2
    assert len(losses) >= 10 and all(map(torch.isfinite, map(torch.tensor, losses)))
    heads = agent.replay.heads_present().tolist()
    assert len(heads) >= 2 and max(heads) < agent.qnet.num_heads  # discovered options' heads are trained
