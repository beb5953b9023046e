"""Atari (Montezuma's Revenge, Venture) as TorchRL envs with the DQN preprocessing and RAM abstractions.

The gymnasium level (:class:`AtariPreprocessing`) does what Mnih et al. (2015) do: frame
skip 4 with the max over the last two raw frames, 84x84 grayscale (PIL's bilinear resize, no
cv2: computed bit for bit by :mod:`daqn.envs.frame_resize` where the frame changed), up to 30
no-op starts, no sticky actions by default. It also puts the true state
into ``info``: ``ram`` (uint8[128]), ``ram_stable`` (the RAM at the last step where the
game's projection says the agent is neither falling nor dying: projections read it so
the abstract state freezes during falls and deaths), ``lives``, ``room`` (the game's own
room id, for the rooms-visited metric) and ``life_lost`` (bool[1]). With
``single_life=True`` the first life loss terminates the episode.

The TorchRL level (:func:`make_atari_env`) wraps that in :class:`daqn.envs.ale_fast.AtariEnv`
(categorical actions, the 4-frame stack built in; the same data as ``GymWrapper`` + ``CatFrames``
at a fraction of the cost) and appends three transforms, ``AbstractStateTransform``,
``OptionSignalTransform`` and ``OptionKeysTransform`` (the planner's option keys, as
``make_env`` installs them for the grid worlds), in an
:class:`~daqn.envs.ale_fast.AtariTransformedEnv`, whose step computes them in one pass.
"""
from __future__ import annotations

from typing import Callable, Optional

import gymnasium as gym
import numpy as np

from daqn.envs.frame_resize import IncrementalBilinearResize

__all__ = ["ATARI_GAMES", "AtariPreprocessing", "make_atari_gym_env", "make_atari_env", "projection_for"]

#: game name -> (ALE id, RAM address of the room id)
ATARI_GAMES = {
    "montezuma": ("ALE/MontezumaRevenge-v5", 3),
    "venture": ("ALE/Venture-v5", 90),
}
NOOP = 0


def _check_game(game: str) -> str:
    if game not in ATARI_GAMES:
        raise ValueError(f"Unknown Atari game {game!r}; choose one of {sorted(ATARI_GAMES)}")
    return game


def projection_for(game: str):
    """The paper's RAM projection F for ``game`` (a fresh object)."""
    _check_game(game)
    if game == "montezuma":
        from daqn.abstraction.montezuma import MontezumaProjection
        return MontezumaProjection()
    from daqn.abstraction.venture import VentureProjection
    return VentureProjection()


class AtariPreprocessing(gym.Wrapper):
    """DQN preprocessing over an ALE env made with ``frameskip=1`` and ``obs_type="grayscale"``.

    Args:
        env: the raw ALE gymnasium env (frame skip 1, grayscale observations).
        frame_skip: raw frames per agent step; the observation is the max of the last two.
        noop_max: reset plays ``U{1..noop_max}`` raw no-op frames (0 disables), drawn from
            the env's seeded ``np_random`` so seeded resets are reproducible.
        screen_size: side of the square output frame.
        single_life: terminate at the first life loss.
        room_address: RAM address of the game's room id (written to ``info["room"]``).
        stable_fn: ``ram -> bool``; ``ram_stable`` is only refreshed when it is True.

    Example:
        >>> import ale_py; gym.register_envs(ale_py)
        >>> env = AtariPreprocessing(gym.make("ALE/Venture-v5", frameskip=1, obs_type="grayscale",
        ...                                   repeat_action_probability=0.0), room_address=90)
        >>> obs, info = env.reset(seed=0)
        >>> obs.shape, obs.dtype, info["room"]
        ((84, 84), dtype('uint8'), 8)
    """

    def __init__(self, env: gym.Env, frame_skip: int = 4, noop_max: int = 30, screen_size: int = 84,
                 single_life: bool = False, room_address: int = 3,
                 stable_fn: Optional[Callable[[np.ndarray], bool]] = None):
        super().__init__(env)
        if int(frame_skip) < 1:
            raise ValueError(f"AtariPreprocessing: frame_skip must be >= 1, got {frame_skip!r}")
        if int(noop_max) < 0:
            raise ValueError(f"AtariPreprocessing: noop_max must be >= 0, got {noop_max!r}")
        if getattr(env.unwrapped, "_frameskip", 1) != 1 or env.observation_space.shape[-1:] == (3,):
            raise ValueError("AtariPreprocessing: make the ALE env with frameskip=1 and obs_type='grayscale'")
        self.frame_skip, self.noop_max, self.screen_size = int(frame_skip), int(noop_max), int(screen_size)
        self.single_life, self.room_address, self.stable_fn = bool(single_life), int(room_address), stable_fn
        self.ale = env.unwrapped.ale
        self.observation_space = gym.spaces.Box(0, 255, (self.screen_size, self.screen_size), np.uint8)
        self._action_set = env.unwrapped._action_set
        height, width = env.observation_space.shape[:2]
        # preallocated: the ALE writes the last two raw screens and the RAM straight into these
        self._screens = np.zeros((2, height, width), np.uint8)
        self._palette = np.zeros((2, height, width), np.uint8)  # the same two frames as palette indices
        self._pooled = np.zeros((height, width), np.uint8)
        # PIL's bilinear resize, bit for bit, recomputing only the rows/columns that changed
        self._resize = IncrementalBilinearResize((height, width), self.screen_size)
        self._lives = 0
        self.ram = np.zeros(self.ale.getRAMSize(), np.uint8)  # RAM after the last step (overwritten)
        self._ram_stable = np.zeros(self.ale.getRAMSize(), np.uint8)

    # ------------------------------------------------------------------ frames
    def _frame(self, a: np.ndarray, b: Optional[np.ndarray]) -> np.ndarray:
        frame = a if b is None else np.maximum(a, b, out=self._pooled)
        return self._resize(frame).copy()  # == PIL Image.resize(BILINEAR) of frame

    @property
    def ram_stable(self) -> np.ndarray:
        """The stable RAM snapshot (the wrapper's own buffer: copy it to keep it)."""
        return self._ram_stable

    @property
    def lives(self) -> int:
        """Lives after the last reset/step."""
        return int(self._lives)

    def _read_ram(self) -> None:
        """Read the RAM into :attr:`ram` and refresh ``ram_stable`` where ``stable_fn`` allows."""
        self.ale.getRAM(self.ram)
        if self.stable_fn is None or self.stable_fn(self.ram):
            self._ram_stable[:] = self.ram

    def _info(self, info: dict, life_lost: bool) -> dict:
        self._read_ram()
        info = dict(info)
        info.update(ram=self.ram.copy(), ram_stable=self._ram_stable.copy(), lives=np.int64(self._lives),
                    room=np.int64(self.ram[self.room_address]), life_lost=np.array([life_lost]))
        return info

    # --------------------------------------------------------------- gym API
    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        if self.noop_max > 0:
            for _ in range(int(self.env.unwrapped.np_random.integers(1, self.noop_max + 1))):
                obs, _, terminated, truncated, info = self.env.step(NOOP)
                if terminated or truncated:
                    obs, info = self.env.reset()
        self._lives = self.ale.lives()
        self._ram_stable = self.ale.getRAM().copy()  # a new episode always starts from its own state
        return self._frame(obs, None), self._info(info, False)

    def advance(self, action: int) -> tuple:
        """One agent step without the gym packaging: ``(frame, reward, terminated, truncated, life_lost)``.

        ``frame`` is a fresh uint8 ``[screen_size, screen_size]`` array; afterwards :attr:`ram`
        and :attr:`ram_stable` hold the new true state (the wrapper's buffers, overwritten by the
        next step). :meth:`step` and :class:`daqn.envs.ale_fast.AtariEnv` both step through here.
        """
        # drive the ALE directly: one gym step per raw frame costs more than the emulation
        ale = self.ale
        ale_action = self._action_set[int(action)]
        skip = self.frame_skip
        screens, palette = self._screens, self._palette
        total, got = 0.0, 0
        for i in range(skip):
            total += ale.act(ale_action)
            if i == skip - 1 and got == 1:
                # the last frame: when its palette indices equal the previous frame's (about
                # half of the steps) so do its gray levels, and the max of the two is that frame
                ale.getScreen(palette[1])
                if palette[1].tobytes() == palette[0].tobytes():
                    got = 1
                else:
                    ale.getScreenGrayscale(screens[1])
                    got = 2
            elif i >= skip - 2:
                ale.getScreenGrayscale(screens[0])
                if i < skip - 1:
                    ale.getScreen(palette[0])
                got = 1
            if ale.game_over():
                break
        if got == 0:  # ended before the last two frames: use the current screen
            ale.getScreenGrayscale(screens[0])
            got = 1
        frame = self._frame(screens[0], None if got == 1 else screens[1])
        terminated = ale.game_over(with_truncation=False)
        truncated = ale.game_truncated()
        lives = ale.lives()
        life_lost = lives < self._lives
        self._lives = lives
        if self.single_life and life_lost:
            terminated = True
        self._read_ram()
        return frame, float(total), bool(terminated), bool(truncated), bool(life_lost)

    def step(self, action):
        frame, total, terminated, truncated, life_lost = self.advance(action)
        info = {"episode_frame_number": self.ale.getEpisodeFrameNumber(), "frame_number": self.ale.getFrameNumber(),
                "ram": self.ram.copy(), "ram_stable": self._ram_stable.copy(), "lives": np.int64(self._lives),
                "room": np.int64(self.ram[self.room_address]), "life_lost": np.array([life_lost])}
        return frame, total, terminated, truncated, info

    # ------------------------------------------------- oracle / search hooks
    def get_state(self):
        """Snapshot for search (ALE state + the wrapper's own memory)."""
        return self.ale.cloneState(), self._ram_stable.copy(), self._lives

    def set_state(self, state) -> None:
        ale_state, ram_stable, lives = state
        self.ale.restoreState(ale_state)
        self._ram_stable, self._lives = ram_stable.copy(), lives

    def current_info(self) -> dict:
        """The true-state ``info`` of the current state (no step taken)."""
        ram = self.ale.getRAM().copy()
        return dict(ram=ram, ram_stable=self._ram_stable.copy(), lives=np.int64(self._lives),
                    room=np.int64(ram[self.room_address]), life_lost=np.array([False]))


def make_atari_gym_env(game: str, frame_skip: int = 4, noop_max: int = 30, repeat_action_probability: float = 0.0,
                       single_life: bool = False, max_episode_frames: int = 108_000, render_mode=None,
                       stable_fn=None) -> AtariPreprocessing:
    """The preprocessed gymnasium env of ``game`` ("montezuma" or "venture")."""
    import ale_py

    ale_id, room_address = ATARI_GAMES[_check_game(game)]
    gym.register_envs(ale_py)
    raw = gym.make(ale_id, frameskip=1, obs_type="grayscale", repeat_action_probability=float(repeat_action_probability),
                   full_action_space=False, max_num_frames_per_episode=int(max_episode_frames), render_mode=render_mode)
    return AtariPreprocessing(raw, frame_skip=frame_skip, noop_max=noop_max, single_life=single_life,
                              room_address=room_address, stable_fn=stable_fn)


def make_atari_env(game: str, frame_skip: int = 4, noop_max: int = 30, repeat_action_probability: float = 0.0,
                   frame_stack: int = 4, single_life: bool = False, step_cap: int = 500, seed=None,
                   device="cpu", max_episode_frames: int = 108_000, abstraction=None, render_mode=None,
                   life_loss_ends_option: bool = True):
    """TorchRL env of an Atari game with 4-frame stack, RAM abstraction, option signal and option keys.

    Writes ``observation`` uint8 ``[frame_stack, 84, 84]``, the true-state keys ``ram``,
    ``ram_stable``, ``lives``, ``room``, ``life_lost``, then ``abstract`` / ``predicates``,
    ``("next", "option_reward"/"option_done"/"option_truncated")`` and the planner's option
    keys (``head``, ``option_id``, ``option_start``, ``option_start_predicates``,
    ``option_goal``, ``epsilon``, ``option_eval``, ``option_steps``, ``option_return``: state
    and observation keys, see :mod:`daqn.abstraction.option_keys`), so a stock TorchRL
    ``Collector`` can run :class:`daqn.planner.module.PlannerPolicy` on it. A life loss ends the
    running option (``life_lost`` is the option signal's life-loss key) unless
    ``life_loss_ends_option=False``: then only game over and a change of abstract state end it,
    the paper's L0 terminal set (the option runs on through the respawn).

    Args:
        game: "montezuma" or "venture".
        abstraction: a :class:`~daqn.abstraction.Projection` to use instead of the game's own.
        (others): see :class:`AtariPreprocessing`; ``seed`` seeds the env (no-op starts included).

    Returns:
        an :class:`~daqn.envs.ale_fast.AtariTransformedEnv` (a ``TransformedEnv`` of
        ``AtariEnv`` with the three transforms ``Compose(AbstractStateTransform,
        OptionSignalTransform, OptionKeysTransform)``).

    Example:
        >>> env = make_atari_env("montezuma", seed=0)
        >>> td = env.reset()
        >>> td["observation"].shape, int(td["room"]), int(td["option_id"])
        (torch.Size([4, 84, 84]), 1, -2)
    """
    from daqn.abstraction.option_keys import OptionKeysTransform
    from daqn.abstraction.option_signal import OptionSignalTransform
    from daqn.abstraction.transform import AbstractStateTransform
    from daqn.envs.ale_fast import AtariEnv, AtariTransformedEnv

    _check_game(game)
    if int(frame_stack) < 1:
        raise ValueError(f"make_atari_env: frame_stack must be >= 1, got {frame_stack!r}")
    projection = projection_for(game) if abstraction is None else abstraction
    for attr in ("spec", "info_keys", "project"):
        if not hasattr(projection, attr):
            raise TypeError(f"make_atari_env: abstraction {projection!r} is not a Projection (no {attr!r})")
    stable_fn = getattr(projection, "is_stable", None)
    gym_env = make_atari_gym_env(game, frame_skip, noop_max, repeat_action_probability, single_life,
                                 max_episode_frames, render_mode, stable_fn)
    # frame stack and true-state keys are built in (daqn.envs.ale_fast: the same data as
    # GymWrapper + info reader + UnsqueezeTransform + CatFrames, a fraction of the overhead)
    base = AtariEnv(gym_env, frame_stack=int(frame_stack), info_spec=projection.info_keys, device=device)
    env = AtariTransformedEnv(
        base, AbstractStateTransform(projection),
        OptionSignalTransform(step_cap=step_cap, life_lost_key="life_lost" if life_loss_ends_option else None),
        OptionKeysTransform(projection.spec.num_attributes, projection.spec.num_predicates),
    )
    env.abstraction = projection.spec
    env.projection = projection
    env.game = game
    if seed is not None:
        env.set_seed(int(seed))
    return env
