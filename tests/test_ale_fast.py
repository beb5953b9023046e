"""AtariEnv (daqn.envs.ale_fast) against the previous GymWrapper + CatFrames stack, step by step.

The reference below is the implementation ``make_atari_env`` had before ``AtariEnv``: the
gym-level ``AtariPreprocessing`` exactly as it was (PIL resize, ``getRAM()`` copies), wrapped in
``GymWrapper`` with ``default_info_dict_reader``, ``UnsqueezeTransform`` and ``CatFrames``, then
the same abstraction transforms. Both are stepped with the same seed and actions (a scripted
death, so life loss and a single-life reset happen, then seeded random actions) and every
transition must agree on every key.
"""
from typing import Callable, Optional

import gymnasium as gym
import numpy as np
import pytest
import torch
from PIL import Image

from daqn.envs.ale_fast import AtariEnv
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
    """The previous ``make_atari_env``: GymWrapper + info reader + UnsqueezeTransform + CatFrames."""
    from torchrl.data import Unbounded
    from torchrl.envs import CatFrames, Compose, GymWrapper, TransformedEnv, UnsqueezeTransform
    from torchrl.envs.gym_like import default_info_dict_reader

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
                   "option": torch.tensor(i % 5), "epsilon": torch.tensor(0.05), "action": torch.tensor(a)})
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
    assert new._fused_step(td) is None  # the chain is no longer the two fused transforms
    for i, (a, b) in enumerate(zip(rollout(new, actions), rollout(old, actions))):
        assert_same(a, b, f"generic step {i}")


def test_batched_envs_step_the_fused_envs():
    from daqn.envs import make_env

    env = make_env("montezuma", num_envs=2, seed=0)
    td = env.rollout(5)
    assert td["next", "observation"].shape == (2, 5, 4, 84, 84) and td["next", "abstract"].shape == (2, 5, 13)
    env.close()


def test_speed_benchmark_reports_the_ratio_and_stages():
    from benchmarks.atari_speed import measure_atari_speed

    out = measure_atari_speed(seconds=0.05, rounds=1)
    stages = {"raw_ale", "gym_preprocessing", "torchrl_base_env", "daqn_env", "daqn_env_step_mdp"}
    assert set(out["ms_per_agent_step"]) == stages and set(out["ratio_vs_raw_ale"]) == stages - {"raw_ale"}
    assert out["ratio"] == out["ratio_vs_raw_ale"]["daqn_env"] > 0
    assert out["raw_ale_frames_per_s"] > 0 and out["torchrl_env_frames_per_s"] > 0
