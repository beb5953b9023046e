"""Double DQN loss mixed with the Monte-Carlo return (MMC), per option head.

The paper trains L0 with Double DQN (van Hasselt et al., 2016) plus the Mixed Monte-Carlo update
of Ostrovski et al. (2017), which speeds up learning on sparse rewards:

    y     = r + gamma * (1 - terminal) * Q_target(s', argmax_a Q_online(s', a))
    y_mix = (1 - beta) * y + beta * R_MC

With ``action_gap`` alpha > 0, y is the advantage-learning target of Bellemare et al. (2016),
``y - alpha * (max_b Q_target(s, b) - Q_target(s, a))``: it keeps the optimal policy but widens
the gap between the best action and the rest. In a grid room a wall bump is worth gamma * V(s),
only 1% below the best move at gamma 0.99, which a network's noise flips; alpha 0.5 doubles
that margin.

Both Q evaluations of s' use the transition's own option head. By default the reward and
terminal flag are the option signal (``("next", "option_reward")``, ``("next", "option_done")``);
``set_keys(reward=("next", "reward"), terminated=("next", "terminated"))`` gives the plain
Double DQN + MMC baseline on the env reward. Truncation never masks bootstrapping.

On data from a stock TorchRL buffer (keys as in :class:`DDQNMMCLoss`'s docstring)::

    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
    from torchrl.envs.transforms import Reward2GoTransform

    rollout["head"] = torch.zeros(rollout.shape, dtype=torch.long)  # one head; daqn's planner writes it
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(100_000), batch_size=32, transform=Reward2GoTransform(
        gamma=0.99, in_keys=[("next", "reward")], out_keys=["mc_return"], done_key="done"))
    rb.extend(rollout)  # whole episodes: the return-to-go is computed when they are written
    loss = DDQNMMCLoss(q_module, gamma=0.99)
    loss.set_keys(reward=("next", "reward"), terminated=("next", "terminated"))
    loss(rb.sample())["loss"].backward()

For DAQN's option runs use ``in_keys=[("next", "option_reward")], done_key="option_done"`` and keep
the default keys (``Reward2GoTransform`` ends a return only at that one done flag; daqn's
:class:`~daqn.agents.replay.OptionReplayBuffer` also ends it at option truncation and episode end).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule
from torchrl.objectives.utils import distance_loss

LOSS_FUNCTIONS = ("l2", "l1", "smooth_l1")

#: how to produce each key the loss reads, by its ``_AcceptedKeys`` field
_KEY_HINTS = {
    "action": "the int64 index of the action taken (categorical action spec)",
    "head": ("the int64 Q-head index of the transition, written by daqn's planner (PlannerPolicy) "
             "at collection time; for data without options (one head) write td['head'] = torch.zeros(td.shape, dtype=torch.long)"),
    "reward": ("written by daqn's OptionSignalTransform (make_env installs it) for the default "
               "('next', 'option_reward'); on the env reward use "
               "loss.set_keys(reward=('next', 'reward'), terminated=('next', 'terminated'))"),
    "terminated": ("written by daqn's OptionSignalTransform for the default ('next', 'option_done'); "
                   "on the env's flag use loss.set_keys(terminated=('next', 'terminated'))"),
    "mc_return": ("the discounted return-to-go of the transition's (option) episode: computed by daqn's "
                  "OptionReplayBuffer, or, on a stock replay buffer, by its transform "
                  "torchrl.envs.transforms.Reward2GoTransform(gamma, in_keys=[<reward key>], "
                  "out_keys=['mc_return'], done_key=<done flag>) when whole episodes are extended"),
}


class MissingKeysError(KeyError):
    """A ``KeyError`` whose message prints as written (``KeyError`` shows the ``repr`` of it)."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


class DDQNMMCLoss(LossModule):
    """Double DQN + Mixed Monte-Carlo loss for a multi-head (option-conditioned) Q module.

    Args:
        value_network: TensorDictModule reading ``observation`` and ``head`` and writing
            ``action_value`` ``[..., A]`` (see :func:`daqn.agents.qnet.make_q_module`).
        gamma: discount factor.
        beta: weight of the Monte-Carlo return in the mixed target (0 = pure Double DQN).
        loss_function: ``"smooth_l1"`` (Huber), ``"l2"`` or ``"l1"``.
        delay_value: keep a separate target copy of the parameters (update it with
            ``torchrl.objectives.HardUpdate``).
        double_dqn: pick the next action with the online net and evaluate it with the target net;
            otherwise use the max of the target net.
        action_gap: advantage-learning weight alpha in [0, 1) (0 = the plain Bellman target).

    The input tensordict needs ``observation``, ``head``, ``action`` (int64 index),
    ``mc_return`` and the ``"next"`` entries (observation, reward, terminated); shapes
    ``[B]`` or ``[B, 1]`` are both accepted for the scalars. The output holds ``loss`` (mean over
    the batch) and ``q_mean``; ``td_error`` (``|Q(s,a) - y_mix|``, shape ``[B]``) is written into
    the input tensordict for prioritized replay. A sample lacking any of ``in_keys`` raises
    :class:`MissingKeysError` (a ``KeyError``) naming each missing key and how to produce it; the
    module docstring gives the recipe for a stock ``TensorDictReplayBuffer``. There is no TorchRL
    value estimator (:meth:`make_value_estimator` explains why).

    Example:
        >>> from daqn.agents.qnet import GridMLP, make_q_module
        >>> loss = DDQNMMCLoss(make_q_module(GridMLP((6, 5, 5)), 4), gamma=0.99, beta=0.1)
    """

    @dataclass
    class _AcceptedKeys:
        """Tensordict keys the loss reads (remap with ``set_keys``).

        Attributes:
            action_value: Q values written by the value network. Defaults to ``"action_value"``.
            action: int64 action index. Defaults to ``"action"``.
            head: int64 Q-head index of the transition. Defaults to ``"head"``.
            reward: reward of the transition. Defaults to ``("next", "option_reward")``.
            terminated: terminal flag that masks bootstrapping. Defaults to ``("next", "option_done")``.
            mc_return: discounted Monte-Carlo return from s. Defaults to ``"mc_return"``.
            priority: where ``|td error|`` is written. Defaults to ``"td_error"``.
        """

        action_value: NestedKey = "action_value"
        action: NestedKey = "action"
        head: NestedKey = "head"
        reward: NestedKey = ("next", "option_reward")
        terminated: NestedKey = ("next", "option_done")
        mc_return: NestedKey = "mc_return"
        priority: NestedKey = "td_error"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    #: None: no TorchRL value estimator; the mixed target is computed in forward (see make_value_estimator)
    default_value_estimator = None
    out_keys = ["loss", "q_mean"]

    value_network: TensorDictModule
    value_network_params: TensorDictParams
    target_value_network_params: TensorDictParams

    def __init__(
        self,
        value_network: TensorDictModule,
        gamma: float = 0.99,
        beta: float = 0.1,
        loss_function: str = "smooth_l1",
        delay_value: bool = True,
        double_dqn: bool = True,
        action_gap: float = 0.0,
    ):
        super().__init__()
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"DDQNMMCLoss: gamma must lie in [0, 1], got {gamma}")
        if not 0.0 <= beta <= 1.0:
            raise ValueError(f"DDQNMMCLoss: beta must lie in [0, 1], got {beta}")
        if not 0.0 <= action_gap < 1.0:
            raise ValueError(f"DDQNMMCLoss: action_gap must lie in [0, 1), got {action_gap}")
        if loss_function not in LOSS_FUNCTIONS:
            raise ValueError(f"DDQNMMCLoss: loss_function must be one of {LOSS_FUNCTIONS}, got {loss_function!r}")
        if double_dqn and not delay_value:
            raise ValueError("DDQNMMCLoss: double_dqn=True requires delay_value=True")
        if not isinstance(value_network, TensorDictModule):
            raise TypeError(
                f"DDQNMMCLoss: value_network must be a TensorDictModule, got {type(value_network).__name__}"
            )
        self.gamma = float(gamma)
        self.beta = float(beta)
        self.action_gap = float(action_gap)
        self.loss_function = loss_function
        self.delay_value = delay_value
        self.double_dqn = double_dqn
        # One online pass over [s, s'] saves a parameter swap and a call per update, but a
        # convolution's backward then runs over both halves (the s' half has no gradient): twice
        # the trunk's backward on Atari frames. Convolutional networks take s' in its own no-grad pass.
        convolutions = (torch.nn.Conv1d, torch.nn.Conv2d, torch.nn.Conv3d)
        self.joint_next_pass = not any(isinstance(m, convolutions) for m in value_network.modules())
        self.convert_to_functional(value_network, "value_network", create_target_params=delay_value)
        self._in_keys = None

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        # No TorchRL value estimator: the target is computed in forward(); just refresh in_keys.
        self._in_keys = None

    def make_value_estimator(self, value_type=None, **hyperparams):
        """Refused: this loss has no TorchRL value estimator (``default_value_estimator`` is None).

        The target is the paper's mixed Monte-Carlo / Double DQN target, computed in ``forward``:
        ``(1 - beta) * (r + gamma * (1 - terminal) * Q_target(s', argmax_a Q_online(s', a))) + beta * R_MC``
        with s' evaluated by the transition's own option head. TorchRL's estimators (TD0, TD1,
        TD(lambda), GAE, VTrace) compute ``r + gamma * V(s')`` from one value network and cannot
        express the online/target argmax, the per-option head or the Monte-Carlo mix.
        """
        raise NotImplementedError(
            f"DDQNMMCLoss.make_value_estimator({value_type!r}): this loss takes no TorchRL value estimator. "
            "Its target is the paper's mixed Monte-Carlo / Double DQN target, computed in forward(): "
            "(1 - beta) * (r + gamma * (1 - terminal) * Q_target(s', argmax_a Q_online(s', a))) + beta * mc_return, "
            "with s' scored by the transition's own option head; TorchRL's estimators (TD0, TD1, TDLambda, GAE, "
            "VTrace) only compute r + gamma * V(s') from one value network. Instead set the discount and the mix "
            "on the loss (DDQNMMCLoss(..., gamma=, beta=, double_dqn=, action_gap=), or loss.gamma = ...), "
            "produce mc_return with torchrl.envs.transforms.Reward2GoTransform on the replay buffer, "
            "or use torchrl.objectives.DQNLoss (one head, no Monte-Carlo mix) with a TorchRL value estimator."
        )

    @property
    def in_keys(self):
        if self._in_keys is None:
            keys = self.tensor_keys
            net_keys = list(self.value_network.in_keys)
            self._in_keys = list(
                dict.fromkeys(
                    [keys.action, keys.head, keys.reward, keys.terminated, keys.mc_return, *net_keys]
                    + [("next", k) if isinstance(k, str) else ("next", *k) for k in net_keys if k != keys.head]
                )
            )
        return self._in_keys

    def _missing_keys_error(self, tensordict: TensorDictBase) -> MissingKeysError:
        """The error naming every key of ``in_keys`` that ``tensordict`` lacks, and how to make it."""
        fields = {getattr(self.tensor_keys, name): name for name in _KEY_HINTS}
        net_keys = set(self.value_network.in_keys)
        missing = [key for key in self.in_keys if tensordict.get(key, None) is None]
        if not missing and tensordict.get("next", None) is None:
            missing = ["next"]
        lines = []
        for key in missing:
            if key in fields:
                hint = _KEY_HINTS[fields[key]]
            elif key in net_keys or (isinstance(key, tuple) and key[0] == "next"):
                hint = "an input of the value network (its in_keys), for s and, under 'next', for s'"
            else:
                hint = "see DDQNMMCLoss.set_keys"
            lines.append(f"  {key!r}: {hint}")
        present = sorted(str(k) for k in tensordict.keys(True, True))
        return MissingKeysError(
            f"DDQNMMCLoss: the input tensordict lacks {', '.join(repr(k) for k in missing)} "
            f"(remap keys with loss.set_keys):\n" + "\n".join(lines) + f"\n  present: {', '.join(present)}"
        )

    def _get(self, tensordict: TensorDictBase, key: NestedKey, batch_shape: torch.Size) -> torch.Tensor:
        value = tensordict.get(key, None)
        if value is None:
            raise self._missing_keys_error(tensordict)
        if value.shape == (*batch_shape, 1):
            value = value.squeeze(-1)
        if value.shape != batch_shape:
            raise ValueError(
                f"DDQNMMCLoss: {key!r} has shape {tuple(value.shape)}, expected {tuple(batch_shape)} "
                f"or {tuple(batch_shape) + (1,)}"
            )
        return value

    def _q_values(self, tensordict: TensorDictBase, params: TensorDictBase) -> torch.Tensor:
        with params.to_module(self.value_network, preserve_module_state=False):
            self.value_network(tensordict)
        return tensordict.get(self.tensor_keys.action_value)

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        keys = self.tensor_keys
        batch_shape = tensordict.batch_size
        action = self._get(tensordict, keys.action, batch_shape)
        if action.is_floating_point() or action.dtype == torch.bool:
            raise TypeError(f"DDQNMMCLoss: action must be an int64 index, got {action.dtype}")
        head = tensordict.get(keys.head, None)
        if head is None:
            raise self._missing_keys_error(tensordict)
        reward = self._get(tensordict, keys.reward, batch_shape).float()
        terminated = self._get(tensordict, keys.terminated, batch_shape).bool()
        mc_return = self._get(tensordict, keys.mc_return, batch_shape).float()
        next_td = tensordict.get("next", None)
        if next_td is None:
            raise self._missing_keys_error(tensordict)

        net_keys = self.value_network.in_keys
        current = tensordict.select(*net_keys, strict=False)
        next_in = next_td.select(*net_keys, strict=False).clone(False)
        if any(current.get(k, None) is None for k in net_keys) or any(
                next_in.get(k, None) is None for k in net_keys if k != keys.head):
            raise self._missing_keys_error(tensordict)
        next_in.set(keys.head, head)
        batch_size = current.numel()
        # Q(s, .) for the loss and, detached, Q(s', .) for the Double DQN argmax
        both = torch.cat([current.reshape(-1), next_in.reshape(-1)], 0)
        if self.joint_next_pass:
            online_q = self._q_values(both, self.value_network_params)
            q_values = online_q[:batch_size].reshape(*batch_shape, -1)
            next_online_q = online_q[batch_size:].detach().reshape(*batch_shape, -1)
        else:
            q_values = self._q_values(current.reshape(-1), self.value_network_params).reshape(*batch_shape, -1)
            with torch.no_grad():
                next_online_q = self._q_values(next_in.reshape(-1).clone(False), self.value_network_params)
            next_online_q = next_online_q.reshape(*batch_shape, -1)
        num_actions = q_values.shape[-1]
        if action.numel() and (int(action.min()) < 0 or int(action.max()) >= num_actions):
            raise IndexError(
                f"DDQNMMCLoss: action indices span [{int(action.min())}, {int(action.max())}] "
                f"but the network has {num_actions} actions"
            )
        chosen_q = q_values.gather(-1, action.long().unsqueeze(-1)).squeeze(-1)

        with torch.no_grad():
            target_params = (
                self.target_value_network_params if self.delay_value else self.value_network_params.detach()
            )
            if self.action_gap:
                target_q = self._q_values(both, target_params)
                next_target_q = target_q[batch_size:].reshape(*batch_shape, -1)
                current_target_q = target_q[:batch_size].reshape(*batch_shape, -1)
                gap = current_target_q.max(-1).values - current_target_q.gather(
                    -1, action.long().unsqueeze(-1)).squeeze(-1)
            else:
                next_target_q = self._q_values(next_in, target_params)
            if self.double_dqn:
                next_action = next_online_q.argmax(-1, keepdim=True)
                next_value = next_target_q.gather(-1, next_action).squeeze(-1)
            else:
                next_value = next_target_q.max(-1).values
            td_target = reward + self.gamma * (~terminated).float() * next_value
            if self.action_gap:
                td_target = td_target - self.action_gap * gap
            mixed_target = (1.0 - self.beta) * td_target + self.beta * mc_return
            tensordict.set(keys.priority, (chosen_q - mixed_target).abs().detach())

        loss = distance_loss(chosen_q, mixed_target, self.loss_function).mean()
        return TensorDict({"loss": loss, "q_mean": chosen_q.detach().mean()}, batch_size=[])
