"""PlannerCollector: the outer DAQN collector that runs L1 options through an L0 policy.

It follows TorchRL's ``Collector`` conventions (iterable, ``frames_per_batch``,
``total_frames``, ``update_policy_weights_()``, ``shutdown()``, ``state_dict()``, and
``env.step_and_maybe_reset``), and adds the L1 loop of the paper's Algorithm 1: for each env
of the batch it keeps the running option; when the option ends (``("next","option_done")``,
``("next","option_truncated")``, the step cap, or the episode end) it hands the L1
experience <s_init, option, summed env reward, F(s_term), terminal> to the planner (which
updates its model and replans) and starts the next option, writing ``option``,
``option_start``, ``option_goal``, ``option_steps``, ``epsilon`` (and ``option_eval``) into
the root TensorDict before the policy acts.

Example:
    >>> collector = PlannerCollector(env, policy, planner, frames_per_batch=64, total_frames=640)
    >>> for batch in collector:        # [B, T] (batched env) or [T] (single env)
    ...     rewards = collector.drain_episode_rewards()
    >>> collector.shutdown()
"""
from __future__ import annotations

from collections import Counter

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase

from daqn.fast_paths import fast_set
from daqn.planner.planner import EXPLORE, OptionChoice, RMaxPlanner


class PlannerCollector:
    """Outer collector around a TorchRL env (batch [] or [B]) and an option-conditioned policy.

    Args:
        env: TorchRL env writing ``abstract``, ``predicates`` and the option signal keys.
        policy: callable TensorDict -> TensorDict reading ``observation``, ``option``,
            ``epsilon`` and writing ``action``.
        planner: the L1 agent (:class:`RMaxPlanner`).
        frames_per_batch: L0 transitions per yielded batch (``T = frames_per_batch // B``).
        total_frames: stop after this collector has collected this many frames (-1: never
            stop; 0: yield nothing). ``frames`` (restored by ``load_state_dict``) is cumulative.
        step_cap: the paper's 500-step option budget (ends an option even if the env does
            not signal truncation).
        evaluate: plan without optimism over known options (evaluation runs).
        reset_at_start: reset the env when iteration first starts.
    """

    def __init__(self, env, policy, planner: RMaxPlanner, frames_per_batch: int, total_frames: int = -1,
                 step_cap: int = 500, evaluate: bool = False, reset_at_start: bool = True):
        self.env, self.policy, self.planner = env, policy, planner
        self.batch_shape = torch.Size(env.batch_size)
        if len(self.batch_shape) > 1:
            raise ValueError(f"PlannerCollector: env batch_size must be [] or [B], got {list(self.batch_shape)}")
        self.num_envs = int(self.batch_shape[0]) if self.batch_shape else 1
        if frames_per_batch < self.num_envs:
            raise ValueError(
                f"PlannerCollector: frames_per_batch={frames_per_batch} is smaller than the "
                f"{self.num_envs} envs of the batch"
            )
        if total_frames < -1:
            raise ValueError(f"PlannerCollector: total_frames must be -1 (no limit) or >= 0, got {total_frames}")
        if step_cap < 1:
            raise ValueError(f"PlannerCollector: step_cap must be >= 1, got {step_cap}")
        self.frames_per_batch = int(frames_per_batch)
        self.steps_per_batch = self.frames_per_batch // self.num_envs
        self.total_frames, self.step_cap = int(total_frames), int(step_cap)
        self.evaluate, self.reset_at_start = bool(evaluate), bool(reset_at_start)
        self.frames = 0  # cumulative, checkpointed
        self._collected = 0  # frames of this collector instance (what total_frames bounds)
        self.option_runs = 0
        self.option_successes = 0
        # failed runs of discovered options: (start state index, option, "terminated" / "timeout" /
        # "other") -> count, this collector's only (what an evaluation report lists; in a
        # single-life grid world "terminated" without success is a death)
        self.option_failures: Counter = Counter()
        self.episodes = 0
        self.episode_rewards: list[float] = []  # finished episodes, drained by the trainer
        self._td: TensorDictBase | None = None
        self._choices: list[OptionChoice | None] = [None] * self.num_envs
        self._steps = np.zeros(self.num_envs, np.int64)
        self._option_reward = np.zeros(self.num_envs)
        self._episode_reward = np.zeros(self.num_envs)
        self._option_cache = None  # (device, {key: tensor}) of the running options

    # --------------------------------------------------------------- helpers
    def _flat(self, td: TensorDictBase, key, trailing: int) -> np.ndarray:
        """Value of ``key`` as a numpy array [B, trailing] (B = 1 for a single env)."""
        return td.get(key).reshape(self.num_envs, trailing).cpu().numpy()

    def _flag(self, td: TensorDictBase, key) -> np.ndarray:
        value = td.get(key, None)
        if value is None:
            return np.zeros(self.num_envs, bool)
        return value.reshape(self.num_envs, -1).cpu().numpy().any(-1)

    def _option_tensors(self, device) -> dict:
        """The running options' keys as tensors, rebuilt only after an option starts.

        Reusing the same tensors across the steps of an option is safe: nothing writes them in
        place and ``torch.stack`` copies them into the batch.
        """
        if self._option_cache is None or self._option_cache[0] != device:
            n = self.planner.config["num_attributes"]
            ch, shape = self._choices, self.batch_shape
            values = {
                "option": torch.tensor([c.head for c in ch], dtype=torch.int64).reshape(shape),
                "option_start": torch.from_numpy(np.stack([c.start for c in ch]).astype(np.int64)).reshape(*shape, n),
                "option_goal": torch.from_numpy(np.stack([c.goal for c in ch]).astype(np.int64)).reshape(*shape, n),
                "epsilon": torch.tensor([c.epsilon for c in ch], dtype=torch.float32).reshape(shape),
                "option_eval": torch.tensor([c.evaluation for c in ch], dtype=torch.bool).reshape(shape),
            }
            if device is not None:
                values = {k: v.to(device) for k, v in values.items()}
            self._option_cache = (device, values)
        return self._option_cache[1]

    def _write_option_keys(self, td: TensorDictBase) -> None:
        """Write the running options of every env into the root ``td`` before the policy acts."""
        dev = td.device
        values = dict(self._option_tensors(dev))
        steps = torch.from_numpy(self._steps.copy()).reshape(self.batch_shape)
        values["option_steps"] = steps if dev is None else steps.to(dev)
        if type(td) is TensorDict and td.batch_size == self.batch_shape:
            for key, value in values.items():  # shapes and device are right by construction
                fast_set(td, key, value)
        else:
            td.update(values)

    def _start_option(self, b: int, abstract: np.ndarray, predicates: np.ndarray,
                      episode_start: bool = False) -> None:
        self._choices[b] = self.planner.choose(abstract, predicates, evaluate=self.evaluate,
                                               episode_start=episode_start)
        self._steps[b] = 0
        self._option_reward[b] = 0.0
        self._option_cache = None

    def _start(self) -> None:
        if self._td is None or self.reset_at_start and self._collected == 0:
            self._td = self.env.reset()
        n, m = self.planner.config["num_attributes"], self.planner.config["num_predicates"]
        abstract, preds = self._flat(self._td, "abstract", n), self._flat(self._td, "predicates", m)
        for b in range(self.num_envs):
            if self._choices[b] is None:
                self._start_option(b, abstract[b], preds[b], episode_start=True)

    # ------------------------------------------------------------------ loop
    def _collect_batch(self) -> TensorDictBase:
        n, m = self.planner.config["num_attributes"], self.planner.config["num_predicates"]
        steps = []
        td = self._td
        for _ in range(self.steps_per_batch):
            self._write_option_keys(td)
            with torch.no_grad():  # acting needs no autograd graph (~2x faster Q net forward)
                td = self.policy(td)
            transition, td = self.env.step_and_maybe_reset(td)
            steps.append(transition)
            nxt = transition.get("next")
            reward = self._flat(nxt, "reward", 1)[:, 0]
            done = self._flag(nxt, "done")
            terminated = self._flag(nxt, "terminated") if nxt.get("terminated", None) is not None else done
            ended = self._flag(nxt, "option_done") | self._flag(nxt, "option_truncated") | done
            self._option_reward += reward
            self._episode_reward += reward
            self._steps += 1
            ended |= self._steps >= self.step_cap
            if ended.any():
                end_abs = self._flat(transition, ("next", "abstract"), n)
                end_pred = self._flat(transition, ("next", "predicates"), m)
                root_abs, root_pred = self._flat(td, "abstract", n), self._flat(td, "predicates", m)
                for b in np.flatnonzero(ended):
                    info = self.planner.record(self._choices[b], float(self._option_reward[b]), end_abs[b],
                                               end_pred[b], bool(terminated[b]))
                    self.option_runs += 1
                    self.option_successes += int(info["success"])
                    choice = self._choices[b]
                    if not info["success"] and choice.option != EXPLORE:
                        how = ("terminated" if terminated[b] else
                               "timeout" if self._steps[b] >= self.step_cap else "other")
                        self.option_failures[(choice.start_index, choice.option, how)] += 1
                    if done[b]:
                        self.episodes += 1
                        self.episode_rewards.append(float(self._episode_reward[b]))
                        self._episode_reward[b] = 0.0
                    # after a reset the root holds the new episode's first state
                    self._start_option(b, root_abs[b], root_pred[b], episode_start=bool(done[b]))
        self._write_option_keys(td)
        self._td = td
        batch = torch.stack(steps, dim=len(self.batch_shape))
        self.frames += self.steps_per_batch * self.num_envs
        self._collected += self.steps_per_batch * self.num_envs
        return batch

    def __iter__(self):
        if self.total_frames == 0:
            return
        self._start()
        while self.total_frames == -1 or self._collected < self.total_frames:
            yield self._collect_batch()

    # ----------------------------------------------------- TorchRL conventions
    def update_policy_weights_(self, *args, **kwargs) -> None:
        """No-op: the policy is shared in-process with the trainer."""

    def shutdown(self) -> None:
        """Close the env (idempotent)."""
        if not getattr(self.env, "is_closed", True):
            self.env.close()

    def drain_episode_rewards(self) -> list[float]:
        """Episode returns finished since the last call (then forgotten)."""
        out, self.episode_rewards = self.episode_rewards, []
        return out

    def running_options(self) -> list[int]:
        """Option id of the running option per env (EXPLORE = -1)."""
        return [EXPLORE if c is None else c.option for c in self._choices]

    def state_dict(self) -> dict:
        return {"frames": self.frames, "option_runs": self.option_runs, "episodes": self.episodes,
                "option_successes": self.option_successes, "planner": self.planner.state_dict()}

    def load_state_dict(self, sd: dict) -> None:
        self.frames, self.option_runs, self.episodes = sd["frames"], sd["option_runs"], sd["episodes"]
        self.option_successes = sd.get("option_successes", 0)
        self.planner.load_state_dict(sd["planner"])
        self._td, self._choices = None, [None] * self.num_envs  # restart options on a fresh reset
        self._option_cache = None
