"""Atari env factory: specs, preprocessing, no-op starts, lives and the single-life variant."""
import numpy as np
import pytest
import torch
from PIL import Image
from torchrl.envs.utils import check_env_specs

from daqn.envs.atari import make_atari_env, make_atari_gym_env
from daqn.envs.atari_scripts import DOWN, MR_FALL_TO_DEATH, MR_LADDER_DOWN


def play(env, actions, stop_when_done=False):
    td = env.reset()
    steps = []
    for a in actions:
        td["action"] = torch.tensor(a)
        td = env.step(td)
        steps.append(td["next"].clone())
        if stop_when_done and bool(td["next", "done"]):
            break
        td = env.step_mdp(td)
    return steps


@pytest.mark.parametrize("game,n_attr", [("montezuma", 13), ("venture", 10)])
def test_specs_and_frames(game, n_attr):
    env = make_atari_env(game, seed=1)
    check_env_specs(env)
    td = env.rollout(5)
    assert td["next", "observation"].shape == (5, 4, 84, 84) and td["observation"].dtype == torch.uint8
    assert td["abstract"].shape == (5, n_attr) and td["abstract"].dtype == torch.int64
    assert td["room"].dtype == torch.int64 and td["ram"].shape == (5, 128)
    for key in ("option_done", "option_reward", "option_truncated", "life_lost"):
        assert ("next", key) in td.keys(True)
    assert env.abstraction.num_attributes == n_attr and env.projection.spec is env.abstraction
    # the stack holds the last 4 frames: the newest frame moves one slot back each step
    assert torch.equal(td["next", "observation"][0, -1], td["next", "observation"][1, -2])


def test_frame_is_resized_max_of_last_two_raw_frames():
    env = make_atari_gym_env("montezuma", noop_max=0)
    env.reset(seed=0)
    ale = env.ale
    state = ale.cloneState()
    screens = []
    for _ in range(4):
        ale.act(env._action_set[DOWN])
        screens.append(ale.getScreenGrayscale())
    expected = np.array(Image.fromarray(np.maximum(screens[2], screens[3])).resize((84, 84), Image.BILINEAR))
    ale.restoreState(state)
    obs, *_ = env.step(DOWN)
    assert obs.shape == (84, 84) and obs.dtype == np.uint8
    assert np.array_equal(obs, expected)


def test_noop_starts_seeded_and_reproducible():
    env = make_atari_gym_env("montezuma", noop_max=30)
    frames = []
    for seed in (3, 3, 4, 5, 6):
        env.reset(seed=seed)
        frames.append(env.ale.getEpisodeFrameNumber())
        assert 1 <= frames[-1] <= 30
    assert frames[0] == frames[1]
    assert len(set(frames)) > 1
    env = make_atari_env("montezuma")
    env.set_seed(7)
    first = env.reset()["ram"]
    env.rollout(3)
    env.set_seed(7)
    assert torch.equal(env.reset()["ram"], first)


@pytest.mark.parametrize("ends_option", [True, False])
def test_life_loss_ends_option_but_not_episode(ends_option):
    env = make_atari_env("montezuma", seed=0, life_loss_ends_option=ends_option)
    steps = play(env, MR_LADDER_DOWN + MR_FALL_TO_DEATH)
    lost = [i for i, s in enumerate(steps) if bool(s["life_lost"])]
    assert len(lost) == 1
    s = steps[lost[0]]
    # the abstract state is frozen through the death, so only the flag can end the option here
    assert torch.equal(s["abstract"], steps[lost[0] - 1]["abstract"])
    assert int(s["lives"]) == 5 and bool(s["option_done"]) == ends_option
    assert not any(bool(t["done"]) for t in steps)  # the game goes on with 5 lives


def test_single_life_terminates_at_first_death():
    steps = play(make_atari_env("montezuma", seed=0, single_life=True),
                 MR_LADDER_DOWN + MR_FALL_TO_DEATH, stop_when_done=True)
    last = steps[-1]
    assert bool(last["terminated"]) and bool(last["life_lost"]) and int(last["lives"]) == 5
    assert not any(bool(t["done"]) for t in steps[:-1])


def test_bad_arguments():
    with pytest.raises(ValueError, match="montezuma"):
        make_atari_env("pong")
    with pytest.raises(ValueError, match="frame_skip"):
        make_atari_gym_env("venture", frame_skip=0)
    with pytest.raises(TypeError, match="Projection"):
        make_atari_env("venture", abstraction=object())
