"""AtariEnv (daqn.envs.ale_fast) against the previous GymWrapper + CatFrames stack, step by step.

The reference below is the implementation ``make_atari_env`` had before ``AtariEnv``: the
gym-level ``AtariPreprocessing`` exactly as it was (PIL resize, ``getRAM()`` copies), wrapped in
``GymWrapper`` with ``default_info_dict_reader``, ``UnsqueezeTransform`` and ``CatFrames``, then
the same three transforms (abstraction, option signal, option keys) on TorchRL's generic path.
Both are stepped with the same seed and actions (a scripted death, so life loss and a
single-life reset happen, then seeded random actions) and every transition must agree on every
key, the option keys included (also with planner-written option keys: counted steps, summed
rewards, NO_OPTION stretches and resets).
"""
from typing import Callable, Optional

import gymnasium as gym
import numpy as np
import pytest
import torch
from PIL import Image

from daqn.abstraction.option_keys import NO_OPTION, OPTION_KEYS
from daqn.envs.ale_fast import AtariEnv, AtariTransformedEnv
from daqn.envs.atari import ATARI_GAMES, make_atari_env, make_atari_gym_env, projection_for
from daqn.envs.atari_scripts import MR_FALL_TO_DEATH, MR_LADDER_DOWN, VENTURE_ENTER_ROOM1


class ReferencePreprocessing(gym.Wrapper):
    """The gym-level preprocessing as it was before the fast path (kept verbatim)."""

    def __init__(self, env, frame_skip=4, noop_max=30, screen_size=84, single_life=False, room_address=3,
                 stable_fn: Optional[Callable[[np.ndarray], bool]] = None):
        super().__init__(env)
        self.frame_skip, self.noop_max, self.screen_size = int(frame_skip), int(noop_max), int(screen_size)
        self.single_life, self.room_address, self.stable_fn = bool(single_life), int(room_address), stable_fn
        self.ale = env.unwrapped.ale
        self.observation_space = gym.spaces.Box(0, 255, (self.screen_size, self.screen_size), np.uint8)
        self._action_set = env.unwrapped._action_set
        height, width = env.observation_space.shape[:2]
        self._screens = np.zeros((2, height, width), np.uint8)
        self._lives = 0
        self._ram_stable = np.zeros(128, np.uint8)

    def _frame(self, a, b):
        frame = a if b is None else np.maximum(a, b)
        img = Image.fromarray(frame).resize((self.screen_size, self.screen_size), Image.BILINEAR)
        return np.array(img, dtype=np.uint8)

    def _info(self, info, life_lost):
        ram = self.ale.getRAM().copy()
        if self.stable_fn is None or self.stable_fn(ram):
            self._ram_stable = ram
        info = dict(info)
        info.update(ram=ram, ram_stable=self._ram_stable.copy(), lives=np.int64(self._lives),
                    room=np.int64(ram[self.room_address]), life_lost=np.array([life_lost]))
        return info

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        if self.noop_max > 0:
            for _ in range(int(self.env.unwrapped.np_random.integers(1, self.noop_max + 1))):
                obs, _, terminated, truncated, info = self.env.step(0)
                if terminated or truncated:
                    obs, info = self.env.reset()
        self._lives = self.ale.lives()
        self._ram_stable = self.ale.getRAM().copy()
        return self._frame(obs, None), self._info(info, False)

    def step(self, action):
        ale_action = self._action_set[int(action)]
        total, got = 0.0, 0
        for i in range(self.frame_skip):
            total += float(self.ale.act(ale_action))
            if i >= self.frame_skip - 2:
                self.ale.getScreenGrayscale(self._screens[got % 2])
                got += 1
            if self.ale.game_over():
                break
        if got == 0:
            self.ale.getScreenGrayscale(self._screens[0])
            got = 1
        frame = self._screens[0] if got == 1 else np.maximum(self._screens[0], self._screens[1])
        terminated = self.ale.game_over(with_truncation=False)
        truncated = self.ale.game_truncated()
        lives = self.ale.lives()
        life_lost = lives < self._lives
        self._lives = lives
        if self.single_life and life_lost:
            terminated = True
        info = {"episode_frame_number": self.ale.getEpisodeFrameNumber(), "frame_number": self.ale.getFrameNumber()}
        return self._frame(frame, None), total, bool(terminated), bool(truncated), self._info(info, life_lost)


def reference_gym_env(game, noop_max=30, single_life=False, max_episode_frames=108_000, stable_fn=None):
    import ale_py

    ale_id, room_address = ATARI_GAMES[game]
    gym.register_envs(ale_py)
    raw = gym.make(ale_id, frameskip=1, obs_type="grayscale", repeat_action_probability=0.0,
                   full_action_space=False, max_num_frames_per_episode=int(max_episode_frames))
    return ReferencePreprocessing(raw, noop_max=noop_max, single_life=single_life, room_address=room_address,
                                  stable_fn=stable_fn)


def reference_env(game, seed=None, frame_stack=4, step_cap=500, life_loss_ends_option=True, **gym_kwargs):
    """The previous ``make_atari_env``: GymWrapper + info reader + UnsqueezeTransform + CatFrames, then
    the three transforms on TorchRL's generic path."""
    from torchrl.data import Unbounded
    from torchrl.envs import CatFrames, Compose, GymWrapper, TransformedEnv, UnsqueezeTransform
    from torchrl.envs.gym_like import default_info_dict_reader

    from daqn.abstraction.option_keys import OptionKeysTransform
    from daqn.abstraction.option_signal import OptionSignalTransform
    from daqn.abstraction.transform import AbstractStateTransform

    projection = projection_for(game)
    base = GymWrapper(reference_gym_env(game, stable_fn=projection.is_stable, **gym_kwargs),
                      categorical_action_encoding=True, device="cpu")
    info_spec = {
        "ram": Unbounded(shape=(128,), dtype=torch.uint8),
        "ram_stable": Unbounded(shape=(128,), dtype=torch.uint8),
        "lives": Unbounded(shape=(), dtype=torch.int64),
        "room": Unbounded(shape=(), dtype=torch.int64),
        "life_lost": Unbounded(shape=(1,), dtype=torch.bool),
    }
    base.set_info_dict_reader(default_info_dict_reader(list(info_spec), spec=info_spec))
    env = TransformedEnv(base, Compose(
        UnsqueezeTransform(dim=-3, in_keys=["observation"]),
        CatFrames(N=int(frame_stack), dim=-3, in_keys=["observation"]),
        AbstractStateTransform(projection),
        OptionSignalTransform(step_cap=step_cap, life_lost_key="life_lost" if life_loss_ends_option else None),
        OptionKeysTransform(projection.spec.num_attributes, projection.spec.num_predicates),
    ))
    if seed is not None:
        env.set_seed(int(seed))
    return env


def actions_for(game, n, seed=0):
    script = MR_LADDER_DOWN + MR_FALL_TO_DEATH if game == "montezuma" else VENTURE_ENTER_ROOM1
    rng = np.random.default_rng(seed)
    return (script + rng.integers(0, 18, size=n).tolist())[:n]  # both games have 18 actions


def rollout(env, actions):
    """``step_and_maybe_reset`` through ``actions`` (as the collector does); the transitions."""
    td = env.reset()
    out = [td.clone()]
    for a in actions:
        td["action"] = torch.tensor(a)
        transition, td = env.step_and_maybe_reset(td)
        out.append(transition.clone())
    return out


def assert_same(a, b, where):
    keys_a, keys_b = set(a.keys(True, True)), set(b.keys(True, True))
    assert keys_a == keys_b, f"{where}: keys differ: {keys_a ^ keys_b}"
    for key in keys_a:
        x, y = a.get(key), b.get(key)
        assert x.dtype == y.dtype and x.shape == y.shape, f"{where}: {key} {x.dtype}{x.shape} vs {y.dtype}{y.shape}"
        assert torch.equal(x, y), f"{where}: {key} differs"


@pytest.mark.parametrize("game,kwargs,n", [
    ("montezuma", {"single_life": True}, 300),  # the scripted death ends the episode: a reset mid-rollout
    ("montezuma", {"noop_max": 0}, 150),
    ("venture", {}, 200),
])
def test_rollout_matches_previous_implementation(game, kwargs, n):
    actions = actions_for(game, n)
    new = rollout(make_atari_env(game, seed=3, **kwargs), actions)
    old = rollout(reference_env(game, seed=3, **kwargs), actions)
    for i, (a, b) in enumerate(zip(new, old)):
        assert_same(a, b, f"{game} step {i}")
    if kwargs.get("single_life"):
        assert any(bool(t["next", "done"]) for t in new[1:]), "the rollout should cross an episode end"
    assert any(bool(t["next", "life_lost"]) for t in new[1:]) or game == "venture"


def test_gym_level_matches_previous_implementation():
    projection = projection_for("montezuma")
    new = make_atari_gym_env("montezuma", stable_fn=projection.is_stable)
    old = reference_gym_env("montezuma", stable_fn=projection.is_stable)
    for env in (new, old):
        env.reset(seed=5)
    obs_new, info_new = new.reset()
    obs_old, info_old = old.reset()
    assert np.array_equal(obs_new, obs_old)
    for a in actions_for("montezuma", 120, seed=1):
        out_new, out_old = new.step(a), old.step(a)
        assert np.array_equal(out_new[0], out_old[0]) and out_new[0].flags.writeable
        assert out_new[1:4] == out_old[1:4]
        assert info_new.keys() == info_old.keys()
        info_new, info_old = out_new[4], out_old[4]
        for key in info_old:
            assert np.array_equal(info_new[key], info_old[key]), key
            assert np.asarray(info_new[key]).dtype == np.asarray(info_old[key]).dtype, key
        # the info arrays are the caller's: stepping again must not change them
        kept = info_new["ram"].copy()
        new.step(0), old.step(0)
        assert np.array_equal(info_new["ram"], kept)


def test_observations_do_not_alias_between_steps():
    env = make_atari_env("montezuma", seed=0)
    steps = rollout(env, [5] * 12)
    first = steps[3]["next", "observation"].clone()
    steps[4]["next", "observation"].zero_()  # a consumer writing in place must not reach the env's stack
    steps2 = rollout(env, [5] * 12)
    assert torch.equal(steps[3]["next", "observation"], first)
    assert steps2[5]["next", "observation"].any()


def test_seeded_resets_and_extra_info_keys():
    from torchrl.data import Unbounded
    from torchrl.envs.utils import check_env_specs

    projection = projection_for("venture")
    info_spec = {**projection.info_keys, "extra": Unbounded(shape=(2,), dtype=torch.float32)}
    env = AtariEnv(make_atari_gym_env("venture", stable_fn=projection.is_stable), frame_stack=2,
                   info_spec=info_spec)
    check_env_specs(env)
    env.set_seed(11)
    a = env.reset()
    env.set_seed(11)
    b = env.reset()
    assert_same(a, b, "reseeded reset")
    assert a["observation"].shape == (2, 84, 84) and torch.equal(a["observation"][0], a["observation"][1])
    assert torch.equal(a["extra"], torch.zeros(2))
    assert env.render is not None and env.gym_env.unwrapped.ale is env.gym_env.ale
    with pytest.raises(ValueError, match="frame_stack"):
        AtariEnv(make_atari_gym_env("venture"), frame_stack=0)


def planner_rollout(env, actions):
    """Like PlannerCollector: planner keys and policy outputs written at the root before each step."""
    td = env.reset()
    start, steps, goal_is_start = td["abstract"].clone(), 0, False
    out = []
    for i, a in enumerate(actions):
        goal = start.clone() if goal_is_start else torch.full_like(start, -1)  # reached / explore options
        td.update({"option_start": start, "option_goal": goal, "option_steps": torch.tensor(steps),
                   "head": torch.tensor(i % 5), "epsilon": torch.tensor(0.05), "action": torch.tensor(a)})
        transition, td = env.step_and_maybe_reset(td)
        out.append(transition.clone())
        nxt = transition["next"]
        steps += 1
        if bool(nxt["option_done"]) or bool(nxt["option_truncated"]) or bool(nxt["done"]):
            start, steps, goal_is_start = td["abstract"].clone(), 0, not goal_is_start
    return out, td


def test_planner_keys_and_extra_root_entries_match_previous_implementation():
    kwargs = {"step_cap": 7, "single_life": True}  # short options: truncations; a death: a reset
    actions = actions_for("montezuma", 160)
    new, new_root = planner_rollout(make_atari_env("montezuma", seed=2, **kwargs), actions)
    old, old_root = planner_rollout(reference_env("montezuma", seed=2, **kwargs), actions)
    for i, (a, b) in enumerate(zip(new, old)):
        assert_same(a, b, f"planner step {i}")
    assert_same(new_root, old_root, "last root")
    truncated = torch.stack([t["next", "option_truncated"] for t in new])
    reached = torch.stack([t["next", "option_reward"] for t in new])
    assert truncated.any() and (reached > 0).any()  # both branches of the option signal ran


@pytest.mark.parametrize("mode", ["step", "rollout"])
def test_step_and_rollout_paths_match_previous_implementation(mode):
    actions = actions_for("montezuma", 60, seed=4)
    envs = [make_atari_env("montezuma", seed=1), reference_env("montezuma", seed=1)]
    if mode == "rollout":  # TorchRL's own loop: reset, step, step_mdp, with a scripted policy
        outs = []
        for env in envs:
            it = iter(actions)
            outs.append(env.rollout(len(actions), policy=lambda td: td.set("action", torch.tensor(next(it)))))
        assert_same(outs[0], outs[1], "rollout")
        return
    tds = [env.reset() for env in envs]
    for i, a in enumerate(actions):
        for j, env in enumerate(envs):
            tds[j]["action"] = torch.tensor(a)
            tds[j] = env.step(tds[j])
        assert_same(tds[0], tds[1], f"step {i}")
        tds = [env.step_mdp(td) for env, td in zip(envs, tds)]


def test_appended_transform_takes_the_generic_path():
    from torchrl.envs import StepCounter

    actions = actions_for("montezuma", 40, seed=5)
    new, old = make_atari_env("montezuma", seed=6), reference_env("montezuma", seed=6)
    for env in (new, old):
        env.append_transform(StepCounter())
    td = new.reset()
    old.reset()  # the same number of resets on both sides
    assert new._fused_step(td) is None  # the chain is no longer the three fused transforms
    for i, (a, b) in enumerate(zip(rollout(new, actions), rollout(old, actions))):
        assert_same(a, b, f"generic step {i}")


def test_batched_envs_step_the_fused_envs():
    from daqn.envs import make_env

    env = make_env("montezuma", num_envs=2, seed=0)
    td = env.rollout(5)
    assert td["next", "observation"].shape == (2, 5, 4, 84, 84) and td["next", "abstract"].shape == (2, 5, 13)
    # the option keys are declared state: the batched env ships the root's to its envs, which count
    td = env.reset()
    td["option_id"] = torch.tensor([1, NO_OPTION])
    for k in range(1, 4):
        td["action"] = torch.tensor([0, 0])
        td = env.step_mdp(env.step(td))
        assert td["option_steps"].tolist() == [k, 0] and td["option_id"].tolist() == [1, NO_OPTION]
    env.close()


def test_speed_benchmark_reports_the_ratio_and_stages():
    from benchmarks.atari_speed import measure_atari_speed

    out = measure_atari_speed(seconds=0.05, rounds=1)
    stages = {"raw_ale", "gym_preprocessing", "torchrl_base_env", "daqn_env", "daqn_env_step_mdp"}
    assert set(out["ms_per_agent_step"]) == stages and set(out["ratio_vs_raw_ale"]) == stages - {"raw_ale"}
    assert out["ratio"] == out["ratio_vs_raw_ale"]["daqn_env"] > 0
    assert out["raw_ale_frames_per_s"] > 0 and out["torchrl_env_frames_per_s"] > 0


# ------------------------------------------------------------------ option keys (OptionKeysTransform)
def ale_of(env):
    """The raw ALE under a fused env or under the reference env."""
    base = env.base_env
    return base.gym_env.ale if isinstance(base, AtariEnv) else base._env.ale


def bump_score(env, points=5):
    """Raise Montezuma's score (BCD, lowest two digits in RAM[21]) by ``points``: the emulator
    then returns that reward at the next step (a real reward, no mock; keep the score < 100)."""
    ale = ale_of(env)
    low = int(ale.getRAM()[21])
    value = (low >> 4) * 10 + (low & 15) + points
    assert value < 100
    ale.setRAM(21, ((value // 10) << 4) | (value % 10))


#: the options the driver below starts in turn: explore, planner options, a stretch without one
OPTION_IDS = (-1, 3, NO_OPTION, 0, 7)


def option_rollout(env, actions, bumps=()):
    """Writes option keys as ``PlannerPolicy`` does where no option runs (``option_id`` NO_OPTION,
    every 4th step: NO_OPTION stretches in between) or the last one ended, then
    ``step_and_maybe_reset``; the env counts and carries them. The score rises before the steps
    in ``bumps`` (rewards inside options). Returns the transitions and the roots after each step."""
    td = env.reset()
    out, roots, k = [], [td.clone()], 0
    for i, a in enumerate(actions):
        fresh = int(td["option_id"]) == NO_OPTION and i % 4 == 0
        if fresh or bool(td["option_done"]) or bool(td["option_truncated"]):
            oid = OPTION_IDS[k % len(OPTION_IDS)]
            goal = td["abstract"].clone()
            goal[0] += 1  # a planner option towards a neighbouring abstract state
            td.update({"head": torch.tensor(k % 3), "option_id": torch.tensor(oid),
                       "option_start": td["abstract"].clone(), "option_start_predicates": td["predicates"].clone(),
                       "option_goal": torch.full_like(goal, -1) if oid == -1 else goal,
                       "epsilon": torch.tensor(0.5 ** k, dtype=torch.float32), "option_eval": torch.tensor(k % 2 == 1),
                       "option_steps": torch.tensor(0), "option_return": torch.tensor(0.0, dtype=torch.float64)})
            k += 1
        if i in bumps:
            bump_score(env)
        td["action"] = torch.tensor(a)
        transition, td = env.step_and_maybe_reset(td)
        out.append(transition.clone())
        roots.append(td.clone())
    return out, roots


@pytest.fixture
def fused_calls(monkeypatch):
    """Counts the steps that computed the option keys on the fused path."""
    calls = []
    inner = AtariTransformedEnv._option_keys_step

    def counting(*args):
        calls.append(1)
        return inner(*args)

    monkeypatch.setattr(AtariTransformedEnv, "_option_keys_step", staticmethod(counting))
    return calls


def assert_reset_defaults(root, where):
    assert int(root["option_id"]) == NO_OPTION and int(root["head"]) == 0, where
    assert int(root["option_steps"]) == 0 and float(root["option_return"]) == 0.0, where
    assert float(root["epsilon"]) == 1.0 and not bool(root["option_eval"]), where
    assert torch.equal(root["option_start"], root["abstract"]), where
    assert torch.equal(root["option_start_predicates"], root["predicates"]), where
    assert bool((root["option_goal"] == -1).all()), where


def test_option_keys_match_generic_path_count_and_reset(fused_calls):
    kwargs = {"step_cap": 6, "single_life": True}  # short options; the scripted death: a reset
    actions = actions_for("montezuma", 150)
    bumps = {3, 4, 13, 30, 33, 70, 71, 100}
    env = make_atari_env("montezuma", seed=2, **kwargs)
    new, new_roots = option_rollout(env, actions, bumps)
    assert len(fused_calls) == len(actions)  # every step took the fused path
    old, old_roots = option_rollout(reference_env("montezuma", seed=2, **kwargs), actions, bumps)
    for i, (a, b) in enumerate(zip(new, old)):
        assert_same(a, b, f"option step {i}")
    for i, (a, b) in enumerate(zip(new_roots, old_roots)):
        assert_same(a, b, f"root {i}")
    assert_reset_defaults(new_roots[0], "first reset")
    # OptionKeysTransform's rule, checked on the values themselves
    for i, t in enumerate(new):
        nxt, where = t["next"], f"step {i}"
        if int(t["option_id"]) != NO_OPTION:
            assert int(nxt["option_steps"]) == int(t["option_steps"]) + 1, where
            assert float(nxt["option_return"]) == float(t["option_return"]) + float(nxt["reward"]), where
            assert torch.equal(nxt["option_start"], t["option_start"]), where
            assert torch.equal(nxt["option_start_predicates"], t["option_start_predicates"]), where
        else:
            assert int(nxt["option_steps"]) == 0 and float(nxt["option_return"]) == 0.0, where
            assert torch.equal(nxt["option_start"], nxt["abstract"]), where
            assert torch.equal(nxt["option_start_predicates"], nxt["predicates"]), where
        for key in ("head", "option_id", "option_goal", "epsilon", "option_eval"):
            assert torch.equal(nxt[key], t[key]), (where, key)
    # the rollout covered: counting, rewards summed over an option, NO_OPTION steps, truncations
    assert max(int(t["next", "option_steps"]) for t in new) >= 5
    assert any(float(t["next", "option_return"]) > float(t["next", "reward"]) > 0 for t in new)
    assert any(float(t["next", "reward"]) > 0 and int(t["option_id"]) == NO_OPTION for t in new)
    assert sum(int(t["option_id"]) == NO_OPTION for t in new) >= 10
    assert any(bool(t["next", "option_truncated"]) for t in new)
    # an episode end: the reset restores the defaults, whatever option ran
    ends = [i for i, t in enumerate(new) if bool(t["next", "done"])]
    assert ends and any(int(new[i]["option_id"]) != NO_OPTION for i in ends)
    for i in ends:
        assert_reset_defaults(new_roots[i + 1], f"reset after step {i}")
    # the fused next root is step_mdp's, key for key
    for i, t in enumerate(new):
        if i not in ends:
            assert_same(new_roots[i + 1], env.step_mdp(t), f"step_mdp after step {i}")


@pytest.mark.parametrize("case", ["none", "some", "some_running", "malformed"])
def test_root_without_option_keys_uses_the_reset_defaults(case, fused_calls):
    drop = {"none": OPTION_KEYS, "some": ("option_id", "option_start", "option_goal", "epsilon"),
            "some_running": ("head", "option_start", "option_steps", "option_return", "option_eval"),
            "malformed": ()}[case]
    actions = actions_for("montezuma", 20, seed=7)
    envs = [make_atari_env("montezuma", seed=4), reference_env("montezuma", seed=4)]
    tds = [env.reset().exclude(*drop) for env in envs]
    for i, a in enumerate(actions):
        for j, env in enumerate(envs):
            tds[j]["action"] = torch.tensor(a)
            if case == "some_running":  # a running option whose count and start the root lacks
                tds[j]["option_id"] = torch.tensor(2)
            if case == "malformed":  # an option key of another shape: the generic path's broadcast
                tds[j].update({"option_id": torch.tensor(2), "option_steps": torch.tensor([i])})
            tds[j] = env.step(tds[j])
        assert_same(tds[0], tds[1], f"{case} step {i}")
        nxt = tds[0]["next"]
        if case == "some_running":  # the defaults, then counted: one step, from the new abstract state
            assert int(nxt["option_steps"]) == 1 and torch.equal(nxt["option_start"], nxt["abstract"])
        if case in ("none", "some"):
            assert int(nxt["option_steps"]) == 0 and torch.equal(nxt["option_start"], nxt["abstract"])
        tds = [env.step_mdp(td).exclude(*drop) for env, td in zip(envs, tds)]
    assert len(fused_calls) == (0 if case == "malformed" else len(actions))


def test_replaced_transform_batched_or_nested_input_take_the_generic_path(fused_calls):
    from daqn.abstraction.option_keys import OptionKeysTransform

    actions = actions_for("montezuma", 30, seed=8)
    new, old = make_atari_env("montezuma", seed=5), reference_env("montezuma", seed=5)
    spec = new.abstraction
    new.transform.transforms[2] = OptionKeysTransform(spec.num_attributes, spec.num_predicates)
    td = new.reset()
    old.reset()  # the same number of resets on both sides
    assert new._fused_step(td) is None  # not the fused chain any more
    for i, (a, b) in enumerate(zip(option_rollout(new, actions)[0], option_rollout(old, actions)[0])):
        assert_same(a, b, f"replaced step {i}")
    assert not fused_calls
    env = make_atari_env("montezuma", seed=5)
    td = env.reset()
    td["action"] = torch.tensor(0)
    assert env._fused_step(td.unsqueeze(0)) is None  # batched input
    td["collector", "traj_ids"] = torch.tensor(3)  # nested input: the fused step, TorchRL's step_mdp
    transition, root = env.step_and_maybe_reset(td)
    assert len(fused_calls) == 1
    assert_same(root, env.step_mdp(transition), "nested root")


def test_check_env_specs_with_option_keys():
    from torchrl.envs.utils import check_env_specs

    env = make_atari_env("montezuma", seed=0)
    check_env_specs(env)
    assert set(OPTION_KEYS) <= set(env.state_keys) and set(OPTION_KEYS) <= set(env.observation_keys)
    assert [type(t).__name__ for t in env.transform] == [
        "AbstractStateTransform", "OptionSignalTransform", "OptionKeysTransform"]


def test_stock_collector_runs_the_planner_policy(fused_calls):
    from tensordict.nn import TensorDictModule, TensorDictSequential
    from torchrl.collectors import Collector

    from daqn.planner.module import PlannerPolicy
    from daqn.planner.planner import RMaxPlanner

    env = make_atari_env("montezuma", seed=0, step_cap=8)
    spec = env.abstraction
    planner = RMaxPlanner(spec.num_attributes, spec.num_predicates, seed=0)
    gen = torch.Generator().manual_seed(0)
    random_l0 = TensorDictModule(lambda obs: torch.randint(0, 18, obs.shape[:-3], generator=gen),
                                 in_keys=["observation"], out_keys=["action"])
    policy = TensorDictSequential(PlannerPolicy(planner), random_l0)
    collector = Collector(env, policy, frames_per_batch=32, total_frames=64, auto_register_policy_transforms=False)
    try:
        batch = torch.cat([b.clone() for b in collector])
    finally:
        collector.shutdown()
    assert batch.shape == (64,) and len(fused_calls) == 64  # the collector's steps are fused
    assert bool((batch["option_id"] != NO_OPTION).all())  # PlannerPolicy started an option at the reset
    steps, next_steps = batch["option_steps"], batch["next", "option_steps"]
    assert torch.equal(next_steps, steps + 1) and int(steps.max()) >= 5  # counted up within options
    ended = (batch["next", "option_done"] | batch["next", "option_truncated"] | batch["next", "done"]).reshape(-1)
    goes_on = ~ended[:-1]  # within an option the next root goes on from this step's count
    assert bool(goes_on.any()) and torch.equal(steps[1:][goes_on], next_steps[:-1][goes_on])
    assert bool((steps[1:][ended[:-1]] == 0).all())  # a new option after each end
    assert torch.equal(batch["next", "option_return"], batch["option_return"] + batch["next", "reward"].reshape(-1))
