"""daqn/fast_paths.py: the private-API shortcuts give the public fallbacks' results, and no other
daqn module touches those private APIs (a TorchRL / tensordict upgrade must cost speed, not correctness)."""
import ast
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.data import Categorical

from daqn import fast_paths
from daqn.agents.policy import make_policy
from daqn.agents.qnet import GridMLP, make_q_module
from daqn.agents.replay import OptionReplayBuffer
from daqn.envs.factory import make_env

DAQN = Path(fast_paths.__file__).parent
OBS = (3, 4, 4)


@pytest.fixture(params=[True, False], ids=["fast", "fallback"])
def enabled(request, monkeypatch):
    monkeypatch.setattr(fast_paths, "ENABLED", request.param)
    return request.param


def _equal(a: TensorDict, b: TensorDict) -> None:
    assert set(a.keys(True, True)) == set(b.keys(True, True))
    for key in a.keys(True, True):
        x, y = a.get(key), b.get(key)
        assert x.dtype == y.dtype and torch.equal(x, y), key


def _both(fn):
    """``fn()`` with the fast paths on, then forced off."""
    out = []
    for on in (True, False):
        saved, fast_paths.ENABLED = fast_paths.ENABLED, on
        try:
            out.append(fn())
        finally:
            fast_paths.ENABLED = saved
    return out


def test_the_installed_versions_still_have_the_private_apis():
    """Fails (instead of silently slowing down) when an upgrade drops what a fast path needs."""
    assert fast_paths._HAS_SET_STR, "TensorDict._set_str changed: fast_set now always validates"
    assert fast_paths._HAS_HOOK_DICTS, "nn.Module hook dicts changed: the policy always takes the general path"


def test_probes_fall_back_when_the_private_api_is_gone(monkeypatch):
    monkeypatch.delattr(TensorDict, "_set_str")
    assert not fast_paths._probe_set_str()
    monkeypatch.undo()
    monkeypatch.delattr(torch.nn.modules.module, "_global_forward_hooks")
    assert not fast_paths._probe_hooks()


def test_fast_set_matches_set(enabled, monkeypatch):
    td = TensorDict(a=torch.zeros(2, 3), batch_size=[2])
    value = torch.ones(2, 4)
    fast_paths.fast_set(td, "b", value)
    fast_paths.fast_set(td, "a", value)  # replaces an entry
    assert td.get("b") is value and td.get("a") is value and sorted(td.keys()) == ["a", "b"]
    monkeypatch.setattr(fast_paths, "_HAS_SET_STR", False)  # as after an upgrade: plain set, validated
    with pytest.raises(RuntimeError):
        fast_paths.fast_set(td, "c", torch.ones(3))


def _daqn_loop(frames=192):
    """The DAQN training loop body (make_env, PlannerCollector, policy, option replay, learner)."""
    from daqn.agents.daqn_agent import DAQNAgent
    from daqn.config import LearnerConfig, NetworkConfig, OptimConfig, PlannerConfig, ReplayConfig

    env = make_env("four_rooms", seed=0, step_cap=8)
    torch.manual_seed(0)
    agent = DAQNAgent(env, device="cpu", seed=0, planner=PlannerConfig(m=2, n_explore=4),
                      network=NetworkConfig(hidden=16), replay=ReplayConfig(capacity=512), optim=OptimConfig(),
                      learner=LearnerConfig(batch_size=8, learning_starts=16))
    collector = agent.make_collector(env, frames_per_batch=32, total_frames=frames)
    batches = []
    for batch in collector:
        agent.observe(batch)
        batches.append(batch)
    assert collector.option_runs > 0 and agent.learner.num_updates > 0
    sample = agent.replay.sample()
    params = TensorDict(dict(agent.qnet.named_parameters()), []).detach().clone()
    env.close()
    return torch.cat(batches), sample, params


def test_daqn_loop_is_identical():
    (batches, sample, params), (batches0, sample0, params0) = _both(_daqn_loop)
    _equal(batches, batches0)  # env step, abstraction, option signal, collector keys, actions
    _equal(sample, sample0)  # replay draws
    _equal(params, params0)  # the updates saw the same data


def _replay(seed=0):
    rb = OptionReplayBuffer(capacity=64, obs_shape=OBS, frame_stack=2, seed=seed, batch_size=8)
    g = torch.Generator().manual_seed(1)
    n = 40
    done = torch.zeros(n, 1, dtype=torch.bool)
    done[[9, 25]] = True
    batch = TensorDict(
        observation=torch.randint(0, 2, (n, *OBS), generator=g, dtype=torch.uint8),
        action=torch.randint(0, 4, (n,), generator=g), head=torch.randint(0, 3, (n,), generator=g),
        next=TensorDict(observation=torch.randint(0, 2, (n, *OBS), generator=g, dtype=torch.uint8),
                        reward=torch.rand(n, 1, generator=g), done=done, terminated=done.clone(),
                        option_reward=torch.rand(n, 1, generator=g), option_done=torch.rand(n, 1, generator=g) < 0.2,
                        batch_size=[n]),
        batch_size=[n],
    )
    rb.extend(batch)
    return rb


def test_replay_draw_matches_rb_sample():
    def draws():
        rb = _replay()
        assert len(rb) > 8
        return torch.stack([rb.sample() for _ in range(5)])

    fast, slow = _both(draws)
    _equal(fast, slow)
    rb = _replay()
    assert torch.equal(rb.column("head"), rb.storage[: len(rb)].get("head"))


def _policy():
    torch.manual_seed(0)
    q = make_q_module(GridMLP(OBS, hidden=(16, 16)), 4, capacity=4)
    q.module.ensure_heads(3)
    return make_policy(q, Categorical(4), generator=torch.Generator().manual_seed(1))


def _obs(shape=(5,), seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict(observation=torch.randint(0, 2, (*shape, *OBS), generator=g, dtype=torch.uint8),
                      head=torch.randint(0, 3, shape, generator=g), epsilon=torch.full(shape, 0.5),
                      batch_size=shape)


def _count_general_calls(monkeypatch):
    calls = []
    general = TensorDictSequential.forward
    monkeypatch.setattr(TensorDictSequential, "forward", lambda self, *a, **k: calls.append(1) or general(self, *a, **k))
    return calls


def test_policy_forward_is_identical_and_the_switch_takes_the_general_path(monkeypatch):
    calls = _count_general_calls(monkeypatch)

    def act():
        policy = _policy()
        return torch.stack([policy(_obs(seed=i)) for i in range(4)])

    fast, slow = _both(act)
    assert len(calls) == 4  # only the forced-off run took the TensorDictSequential path
    _equal(fast, slow)


def test_policy_hooks_and_selected_keys_take_the_general_path(monkeypatch):
    monkeypatch.setattr(fast_paths, "ENABLED", True)
    calls = _count_general_calls(monkeypatch)
    policy = _policy()
    seen = []
    handle = policy.module[1].register_forward_hook(lambda *a: seen.append(1))
    policy(_obs())
    assert seen == [1] and len(calls) == 1  # the hook ran: the QValueModule was called
    handle.remove()
    policy(_obs())
    assert len(calls) == 1  # direct path again
    handle = torch.nn.modules.module.register_module_forward_hook(lambda *a: None)
    try:
        policy(_obs())
    finally:
        handle.remove()
    assert len(calls) == 2
    policy.select_out_keys("action")
    out = policy(_obs())
    assert len(calls) == 3 and "action_value" not in out.keys()


# --------------------------------------------------------------------- source scan
#: private attributes of TensorDict / TensorDictSequential, replay buffers and their storage /
#: sampler / writer, nn.Module hooks and TorchRL env wrappers
PRIVATE = {
    "_set_str", "_set_tuple", "_set_at_str", "_set_at_tuple", "_get_str", "_get_tuple", "_tensordict",
    "_batch_size", "_validate_value", "_convert_inplace", "_select_before_return", "_complete_out_keys",
    "_out_keys_apparent",
    "_sampler", "_storage", "_writer", "_transform", "_sample_unit", "_replay_lock", "_write_lock",
    "_futures_lock", "_collate_fn", "_prefetch_queue", "_len", "_len_value", "_is_full", "_len_along_dim0",
    "_total_shape", "_set_sample_names", "_cursor", "_write_count",
    "_forward_hooks", "_forward_pre_hooks", "_backward_hooks", "_backward_pre_hooks",
    "_forward_hooks_with_kwargs", "_forward_pre_hooks_with_kwargs", "_forward_hooks_always_called",
    "_global_forward_hooks", "_global_forward_pre_hooks", "_global_backward_hooks",
    "_env", "_envs", "_build_env", "_constructor_kwargs",
}
#: known uses outside fast_paths.py, each with why it stays: (file, attribute)
ALLOWED: set[tuple[str, str]] = set()


def private_uses(source: str) -> list[tuple[int, str]]:
    """(line, attribute) of each private attribute touched on anything but ``self`` / ``cls``."""
    uses = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Attribute) and node.attr in PRIVATE:
            if not (isinstance(node.value, ast.Name) and node.value.id in ("self", "cls")):
                uses.append((node.lineno, node.attr))
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
              and node.func.id in ("getattr", "hasattr", "setattr", "delattr") and len(node.args) >= 2
              and isinstance(node.args[1], ast.Constant) and node.args[1].value in PRIVATE):
            uses.append((node.lineno, node.args[1].value))
    return uses


def test_the_scan_sees_private_uses():
    src = ("td._set_str('a', v)\nrb._sampler.sample(rb._storage, 3)\nself._storage._storage\n"
           "getattr(m, '_forward_hooks')\nenv.base_env._env\nself._storage.set(i, v)\n")
    assert sorted(private_uses(src)) == [(1, "_set_str"), (2, "_sampler"), (2, "_storage"), (3, "_storage"),
                                         (4, "_forward_hooks"), (5, "_env")]


def test_no_private_torchrl_api_outside_fast_paths():
    found = []
    for path in sorted(DAQN.rglob("*.py")):
        rel = path.relative_to(DAQN).as_posix()
        if rel == "fast_paths.py":
            continue
        for line, attr in private_uses(path.read_text()):
            if (rel, attr) not in ALLOWED:
                found.append(f"daqn/{rel}:{line}: .{attr}")
    assert not found, "private API outside daqn/fast_paths.py:\n" + "\n".join(found)
