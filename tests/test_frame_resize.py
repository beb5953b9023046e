"""IncrementalBilinearResize: bit-exact PIL bilinear resize of frame streams, recomputing changes only."""
import numpy as np
import pytest

from daqn.envs.atari import make_atari_gym_env
from daqn.envs.frame_resize import IncrementalBilinearResize, pil_bilinear


def game_frames(game, n, seed=0):
    """Max-pooled raw frames of ``n`` agent steps of seeded random play (what the wrapper resizes)."""
    env = make_atari_gym_env(game, noop_max=0)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    frames = []
    for _ in range(n):
        env.advance(int(rng.integers(env.action_space.n)))
        frames.append(np.maximum(env._screens[0], env._screens[1]))
    return frames


@pytest.mark.parametrize("game", ["montezuma", "venture"])
def test_matches_pil_on_game_frames(game):
    resize = IncrementalBilinearResize((210, 160), 84)
    assert resize.exact
    for i, frame in enumerate(game_frames(game, 150)):
        assert np.array_equal(resize(frame), pil_bilinear(frame, 84)), f"{game} frame {i}"


def test_matches_pil_on_random_edits_and_repeats():
    rng = np.random.default_rng(1)
    resize = IncrementalBilinearResize((210, 160), 84)
    frame = rng.integers(0, 256, (210, 160), dtype=np.uint8)
    for step in range(200):
        frame = frame.copy()
        for _ in range(int(rng.integers(0, 4))):  # 0 edits: an unchanged frame
            r0, c0 = int(rng.integers(0, 210)), int(rng.integers(0, 160))
            r1, c1 = min(210, r0 + int(rng.integers(1, 60))), min(160, c0 + int(rng.integers(1, 60)))
            frame[r0:r1, c0:c1] = rng.integers(0, 256, (r1 - r0, c1 - c0))
        if step % 50 == 49:
            frame = np.full((210, 160), 255 * (step % 100 == 99), np.uint8)  # the extremes
        assert np.array_equal(resize(frame), pil_bilinear(frame, 84)), step
    # a non-contiguous frame (a view) takes the byte-compare path
    big = rng.integers(0, 256, (210, 320), dtype=np.uint8)
    assert np.array_equal(resize(big[:, ::2]), pil_bilinear(np.ascontiguousarray(big[:, ::2]), 84))


def test_other_geometry_and_fallback_to_pil():
    rng = np.random.default_rng(2)
    resize = IncrementalBilinearResize((250, 160), 84)  # 250/84: no exact box arithmetic needed
    frames = [rng.integers(0, 256, (250, 160), dtype=np.uint8) for _ in range(3)]
    frames[1][100:120] = 0
    for f in frames:
        assert np.array_equal(resize(f), pil_bilinear(f, 84))
    resize.exact = False  # as after a failed self-check: every frame goes to PIL
    assert np.array_equal(resize(frames[2]), pil_bilinear(frames[2], 84))
    with pytest.raises(ValueError, match="expected uint8"):
        IncrementalBilinearResize((210, 160), 84)(np.zeros((84, 84), np.uint8))


def test_wrapper_frames_are_fresh_arrays():
    env = make_atari_gym_env("montezuma", noop_max=0)
    first, _ = env.reset(seed=0)
    obs, *_ = env.step(0)
    obs2, *_ = env.step(5)
    assert obs.flags.writeable and obs is not obs2 and not np.shares_memory(obs, obs2)
    assert first.shape == obs.shape == (84, 84) and obs.dtype == np.uint8
