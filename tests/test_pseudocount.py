"""Tests of the pseudo-count density model, the bonus and its TorchRL transform."""

import itertools
import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from torchrl.envs import GymWrapper, SerialEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

from benchmarks.density import measure_density_update_us
from daqn.agents.intrinsic import PseudoCountBonusTransform
from daqn.agents.pseudocount import (
    GRID_LEVELS,
    PixelDensityModel,
    PseudoCounter,
    atari_symbols,
    grid_symbols,
)


def all_frames(shape, levels):
    for values in itertools.product(range(levels), repeat=shape[0] * shape[1]):
        yield np.array(values, dtype=np.int64).reshape(shape)


def grid_frame(cell, size=11):
    """Walled square room (code 1) with the agent (code 5) at `cell`."""
    frame = np.zeros((size, size), dtype=np.int64)
    frame[0, :] = frame[-1, :] = frame[:, 0] = frame[:, -1] = 1
    frame[cell] = 5
    return frame


# ----------------------------------------------------------------- density model
@pytest.mark.parametrize("shape,levels,rows_per_pixel,regions", [((2, 2), 2, 64, 1), ((2, 3), 3, 4, 2)])
def test_probabilities_sum_to_one_over_all_frames(shape, levels, rows_per_pixel, regions):
    # (2,3) with 3 levels and 4 rows per pixel hashes depths 2..4 (16+ contexts): still normalised
    model = PixelDensityModel(shape, levels, regions=regions, rows_per_pixel=rows_per_pixel)
    rng = np.random.default_rng(0)
    for step in range(12):
        model.update(rng.integers(0, levels, size=shape), region=step % regions)
    for region in range(regions):
        total = sum(math.exp(model.log_prob(f, region)) for f in all_frames(shape, levels))
        assert total == pytest.approx(1.0, abs=1e-9)


def test_uniform_before_any_data():
    model = PixelDensityModel((3, 4), levels=5)
    assert model.log_prob(np.zeros((3, 4), dtype=np.int64)) == pytest.approx(12 * math.log(1 / 5))


def test_repeated_frame_gets_more_probable():
    model = PixelDensityModel((8, 8), levels=4)
    rng = np.random.default_rng(1)
    frame = rng.integers(0, 4, size=(8, 8))
    for _ in range(10):  # other frames first
        model.update(rng.integers(0, 4, size=(8, 8)))
    log_probs = []
    for _ in range(10):
        log_probs.append(model.log_prob(frame))
        model.update(frame)
    assert all(b > a for a, b in zip(log_probs, log_probs[1:]))
    assert log_probs[-1] > log_probs[0] / 5  # from ~uniform (64 log 1/4) to a well-predicted frame


def test_rho_prime_is_the_probability_after_the_update():
    model = PixelDensityModel((6, 7), levels=8)
    rng = np.random.default_rng(2)
    for _ in range(30):
        frame = rng.integers(0, 3, size=(6, 7))
        log_rho, log_rho_prime = model.log_prob_and_update(frame)
        assert model.log_prob(frame) == pytest.approx(log_rho_prime, abs=1e-9)
        assert log_rho_prime > log_rho


def test_commit_false_leaves_the_model_unchanged():
    model = PixelDensityModel((5, 5), levels=4)
    frame = np.eye(5, dtype=np.int64)
    model.update(frame)
    before = model.table.copy()
    first = model.log_prob_and_update(frame, commit=False)
    assert np.array_equal(model.table, before) and model.frames_seen == 1
    assert model.log_prob_and_update(frame, commit=False) == first


def test_regions_have_separate_statistics():
    model = PixelDensityModel((4, 4), levels=3, regions=2)
    frame = np.ones((4, 4), dtype=np.int64)
    fresh = model.log_prob(frame, region=1)
    for _ in range(5):
        model.update(frame, region=0)
    assert model.log_prob(frame, region=0) > fresh + 5
    assert model.log_prob(frame, region=1) == pytest.approx(fresh)


def test_bad_input_is_rejected_with_clear_errors():
    model = PixelDensityModel((4, 4), levels=3, regions=2)
    with pytest.raises(ValueError, match="shape"):
        model.update(np.zeros((4, 5), dtype=np.int64))
    with pytest.raises(ValueError, match=r"\[0, 3\)"):
        model.update(np.full((4, 4), 3))
    with pytest.raises(TypeError, match="integer"):
        model.update(np.zeros((4, 4), dtype=np.float32))
    with pytest.raises(ValueError, match="region 2"):
        model.update(np.zeros((4, 4), dtype=np.int64), region=2)
    with pytest.raises(ValueError, match="power of 2"):
        PixelDensityModel((4, 4), levels=3, rows_per_pixel=48)


def test_state_dict_round_trip():
    model = PixelDensityModel((5, 5), levels=4)
    rng = np.random.default_rng(3)
    for _ in range(20):
        model.update(rng.integers(0, 4, size=(5, 5)))
    counter = PseudoCounter(model, beta=0.1)
    state = counter.state_dict()
    restored = PseudoCounter(PixelDensityModel((5, 5), levels=4), beta=0.05)
    restored.load_state_dict(state)
    probe = rng.integers(0, 4, size=(5, 5))
    assert restored.beta == 0.1 and restored.model.frames_seen == 20
    assert restored.model.log_prob(probe) == model.log_prob(probe)
    with pytest.raises(ValueError, match="levels"):
        PixelDensityModel((5, 5), levels=3).load_state_dict(model.state_dict())


# ----------------------------------------------------------------- pseudo-counts
def test_pseudo_count_formula_and_edge_cases():
    rho, rho_prime = 0.2, 0.3
    expected = rho * (1 - rho_prime) / (rho_prime - rho)
    assert PseudoCounter.pseudo_count(math.log(rho), math.log(rho_prime)) == pytest.approx(expected)
    # tiny probabilities: N -> 1 / (rho'/rho - 1)
    n = PseudoCounter.pseudo_count(-5000.0, -5000.0 + 0.01)
    assert n == pytest.approx(1 / math.expm1(0.01))
    assert PseudoCounter.pseudo_count(-10.0, -10.0) == math.inf
    assert PseudoCounter.pseudo_count(-10.0, -11.0) == math.inf
    assert PseudoCounter.pseudo_count(-3000.0, -10.0) == 0.0  # huge gain, no overflow
    assert PseudoCounter.pseudo_count(-3.0, 0.0) == 0.0  # rho' = 1
    counter = PseudoCounter(PixelDensityModel((2, 2), 2), beta=0.05)
    assert counter.bonus_from_count(math.inf) == 0.0
    assert counter.bonus_from_count(0.0) == pytest.approx(0.05 / math.sqrt(0.01))
    assert counter.bonus_from_count(99.99) == pytest.approx(0.005)


def test_pseudo_count_tracks_the_true_count_on_grid_frames():
    # one target frame seen n times, 3 other agent positions between visits:
    # N must stay within a factor 2 of n for n = 1..50
    counter = PseudoCounter(PixelDensityModel((11, 11), levels=GRID_LEVELS))
    rng = np.random.default_rng(4)
    cells = [(y, x) for y in range(1, 10) for x in range(1, 10)]
    target = (5, 5)
    others = [c for c in cells if c != target]
    ratios = []
    for n in range(51):
        for _ in range(3):
            counter.count(grid_frame(others[rng.integers(len(others))]))
        count = counter.count(grid_frame(target))
        if n == 0:
            assert count < 0.1  # never seen: near zero
        else:
            ratios.append(count / n)
    assert 0.5 <= min(ratios) and max(ratios) <= 2.0, ratios


def test_bonus_falls_with_repetition_and_novel_frames_get_more():
    counter = PseudoCounter(PixelDensityModel((11, 11), levels=GRID_LEVELS), beta=0.05)
    bonuses = [counter.bonus(grid_frame((3, 3))) for _ in range(20)]
    assert all(b < a for a, b in zip(bonuses, bonuses[1:]))
    familiar = counter.bonus(grid_frame((3, 3)), update=False)
    novel = counter.bonus(grid_frame((7, 8)), update=False)
    assert novel > 5 * familiar


def test_atari_preprocessing_pools_and_quantises():
    rng = np.random.default_rng(5)
    frame = rng.integers(0, 256, size=(84, 84), dtype=np.uint8)
    symbols = atari_symbols(frame)
    expected = (frame.reshape(42, 2, 42, 2).mean(axis=(1, 3)) * 8 / 256).astype(np.int64)
    assert symbols.shape == (42, 42) and np.array_equal(symbols, expected)
    assert atari_symbols(np.full((84, 84), 255, np.uint8)).max() == 7
    stack = np.stack([np.zeros((84, 84), np.uint8), frame])
    assert np.array_equal(atari_symbols(torch.from_numpy(stack)), expected)  # last frame of a stack
    with pytest.raises(TypeError, match="uint8"):
        atari_symbols(frame.astype(np.float32))


def test_grid_preprocessing_codes_cells():
    planes = np.zeros((6, 3, 4), dtype=np.uint8)
    planes[0, 0, :] = 1  # walls on the top row
    planes[1, 1, 1] = 1  # key
    planes[2, 1, 2] = 1  # door
    planes[3, 2, 0] = 1  # trap
    planes[4, 1, 1] = 1  # agent on the key: agent wins
    planes[5, 2, 3] = 1  # status bit
    codes = grid_symbols(planes)
    assert codes.tolist() == [[1, 1, 1, 1], [0, 5, 3, 0], [4, 0, 0, 6]]
    assert codes.max() < GRID_LEVELS
    with pytest.raises(ValueError, match=r"\[6,H,W\]"):
        grid_symbols(planes[:5])


# --------------------------------------------------------------------- transform
class CorridorEnv(gym.Env):
    """Agent walks a 5-cell corridor in grid planes; cells 3,4 are room 1; reward 1 at the end."""

    def __init__(self):
        self.observation_space = spaces.Dict(
            {
                "observation": spaces.Box(0, 1, (6, 3, 5), np.uint8),
                "room": spaces.Box(0, 1, (1,), np.int64),
            }
        )
        self.action_space = spaces.Discrete(2)
        self.x = 0

    def _obs(self):
        planes = np.zeros((6, 3, 5), dtype=np.uint8)
        planes[0, 0, :] = 1
        planes[4, 1, self.x] = 1
        return {"observation": planes, "room": np.array([self.x // 3], dtype=np.int64)}

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.x = 0
        return self._obs(), {}

    def step(self, action):
        self.x = int(np.clip(self.x + (1 if action == 1 else -1), 0, 4))
        return self._obs(), float(self.x == 4), False, False, {}


def make_transformed_env():
    counter = PseudoCounter(PixelDensityModel((3, 5), GRID_LEVELS, regions=2), preprocess=grid_symbols)
    return TransformedEnv(GymWrapper(CorridorEnv()), PseudoCountBonusTransform(counter))


def test_transform_writes_bonus_and_total_reward():
    env = make_transformed_env()
    check_env_specs(env)
    transform = env.transform
    seen = transform.counter.model.frames_seen  # check_env_specs stepped the env too
    td = env.rollout(8)
    bonus, total, reward = td["next", "intrinsic_reward"], td["next", "im_reward"], td["next", "reward"]
    assert bonus.shape == total.shape == reward.shape == (8, 1)
    assert bonus.dtype == total.dtype == torch.float32
    assert torch.all(bonus > 0)
    assert torch.allclose(total, reward + bonus)
    assert set(reward.unique().tolist()) <= {0.0, 1.0}  # env reward untouched
    assert transform.counter.model.frames_seen == seen + 8
    with transform.frozen():
        env.rollout(4)
    assert transform.counter.model.frames_seen == seen + 8 and transform.update
    # the checkpoint carries the density model
    fresh = make_transformed_env().transform
    fresh.load_state_dict(transform.state_dict())
    assert fresh.counter.model.frames_seen == seen + 8


def test_transform_bonus_falls_for_revisited_frames_and_uses_rooms():
    env = make_transformed_env()
    counter = env.transform.counter
    right = torch.tensor([0, 1])
    first = env.rollout(4, policy=lambda td: td.set("action", right))["next", "intrinsic_reward"]
    second = env.rollout(4, policy=lambda td: td.set("action", right))["next", "intrinsic_reward"]
    assert torch.all(second < first)
    # cell 3 lives in room 1: the same planes in room 0 are novel to the model
    planes = CorridorEnv()
    planes.x = 3
    obs = planes._obs()["observation"]
    assert counter.count(obs, region=1, update=False) > 1.0
    assert counter.count(obs, region=0, update=False) < 0.1


def test_transform_on_a_batched_env():
    counter = PseudoCounter(PixelDensityModel((3, 5), GRID_LEVELS, regions=2), preprocess=grid_symbols)
    env = TransformedEnv(SerialEnv(2, lambda: GymWrapper(CorridorEnv())), PseudoCountBonusTransform(counter))
    td = env.rollout(5)
    assert td["next", "intrinsic_reward"].shape == (2, 5, 1)
    assert torch.allclose(td["next", "im_reward"], td["next", "reward"] + td["next", "intrinsic_reward"])
    assert counter.model.frames_seen == 10
    env.close()


def test_density_update_costs_a_few_emulator_frames():
    """The bonus runs once per agent step (4 emulator frames), so it should cost about as much as
    the step. Measured as a ratio in this process: the shared machines' absolute speed varies;
    the least disturbed block's ratio, as other processes slow the density tables more."""
    result = measure_density_update_us(frames=500, ale_frames=1_000)
    assert 0 < result["density_over_raw_ale_frame_min"] <= result["density_over_raw_ale_frame"], result
    assert result["density_over_raw_ale_frame_min"] < 10, result
