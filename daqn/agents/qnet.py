"""L0 Q-network: one trunk shared by every option, one linear head per option.

The paper ("Low Level Learner") shares every layer except the last fully connected one between
the option policies, so the behaviour of one option is fully given by its head. The heads live in
stacked parameter tensors (``capacity x A x F`` weights, ``capacity x A`` biases) and are gathered
per sample by the integer ``head`` key, so one forward pass serves a batch with mixed options and
a batch of option ``k`` only sends gradient to head ``k`` and the trunk.
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule
from torch import nn

NATURE_FRAME_SIZE = 84


class NatureCNN(nn.Module):
    """The DQN "Nature" convolutional trunk (Mnih et al., 2015) for 84x84 frames.

    Input is uint8 ``[..., C, 84, 84]`` scaled by 1/255 inside (float input is taken as already in
    [0, 1]). With ``in_channels=1`` a bare frame ``[..., 84, 84]`` also works: the channel dim is
    added (a tensor whose third-last dim is 1 is taken as already having it).

    Args:
        in_channels: number of stacked frames (4 for the Atari frame stack).

    Example:
        >>> trunk = NatureCNN(in_channels=4)
        >>> trunk(torch.zeros(2, 4, 84, 84, dtype=torch.uint8)).shape
        torch.Size([2, 512])
    """

    feature_dim = 512

    def __init__(self, in_channels: int = 4):
        super().__init__()
        if in_channels < 1:
            raise ValueError(f"NatureCNN: in_channels must be >= 1, got {in_channels}")
        self.in_channels = in_channels
        self.conv = nn.Sequential(
            nn.Conv2d(in_channels, 32, kernel_size=8, stride=4),
            nn.ReLU(),
            nn.Conv2d(32, 64, kernel_size=4, stride=2),
            nn.ReLU(),
            nn.Conv2d(64, 64, kernel_size=3, stride=1),
            nn.ReLU(),
        )
        self.fc = nn.Sequential(nn.Linear(64 * 7 * 7, self.feature_dim), nn.ReLU())

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        x = observation
        if self.in_channels == 1 and (x.ndim == 2 or x.shape[-3] != 1):
            x = x.unsqueeze(-3)
        if x.ndim < 3 or tuple(x.shape[-3:]) != (self.in_channels, NATURE_FRAME_SIZE, NATURE_FRAME_SIZE):
            raise ValueError(
                f"NatureCNN: expected observation [..., {self.in_channels}, 84, 84], "
                f"got shape {tuple(observation.shape)}"
            )
        batch_shape = x.shape[:-3]
        x = x.reshape(-1, *x.shape[-3:])
        x = x.float() / 255.0 if x.dtype == torch.uint8 else x.float()
        features = self.fc(self.conv(x).flatten(1))
        return features.reshape(*batch_shape, self.feature_dim)


class GridMLP(nn.Module):
    """Small MLP trunk for the compact grid observation (uint8 0/1 planes, e.g. ``[6, H, W]``).

    The last ``len(obs_shape)`` dims are flattened; everything before them is batch. A scalar
    observation (``obs_shape=()``, e.g. a cell index) is one input.

    Args:
        obs_shape: shape of one observation, e.g. ``(6, 11, 11)``.
        hidden: sizes of the hidden layers; the last one is the feature size.

    Example:
        >>> trunk = GridMLP((6, 5, 5))
        >>> trunk(torch.zeros(3, 6, 5, 5, dtype=torch.uint8)).shape
        torch.Size([3, 256])
    """

    def __init__(self, obs_shape: Sequence[int], hidden: Sequence[int] = (256, 256)):
        super().__init__()
        self.obs_shape = tuple(int(s) for s in obs_shape)
        if any(s < 1 for s in self.obs_shape):
            raise ValueError(f"GridMLP: obs_shape must be positive sizes, got {obs_shape}")
        if not hidden:
            raise ValueError("GridMLP: hidden must name at least one layer size")
        layers: list[nn.Module] = []
        width = math.prod(self.obs_shape)
        for size in hidden:
            layers += [nn.Linear(width, int(size)), nn.ReLU()]
            width = int(size)
        self.mlp = nn.Sequential(*layers)
        self.feature_dim = width

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        nd = len(self.obs_shape)
        if tuple(observation.shape[observation.ndim - nd:]) != self.obs_shape or observation.ndim < nd:
            raise ValueError(
                f"GridMLP: expected observation [..., {', '.join(map(str, self.obs_shape))}], "
                f"got shape {tuple(observation.shape)}"
            )
        x = observation.unsqueeze(-1) if nd == 0 else observation.flatten(observation.ndim - nd)
        return self.mlp(x.float())


class _GatherHeads(torch.autograd.Function):
    """``weight[index]`` whose gradient is a sparse tensor holding only the gathered rows.

    Why: the dense gradient of a gather is a fresh tensor of the whole stack (74 MB for the
    Atari network's 2,000 heads) that is zero outside the batch's few heads; allocating it and
    reading it again for the gradient norm cost more than the trunk's backward pass.
    """

    @staticmethod
    def forward(ctx, weight: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
        ctx.save_for_backward(index)
        ctx.weight_shape = weight.shape
        return weight[index]

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        (index,) = ctx.saved_tensors
        # rows may repeat (one head for several samples): DQNLearner coalesces (sums) them
        return torch.sparse_coo_tensor(index.unsqueeze(0), grad, ctx.weight_shape, is_coalesced=False,
                                       check_invariants=False), None


class MultiHeadQNet(nn.Module):
    """Shared trunk plus one linear Q head per option, selected per sample by ``head``.

    All ``capacity`` heads are allocated (and initialised like ``nn.Linear``) up front so the
    parameter shapes never change (optimizer state and target copies stay valid); ``num_heads``
    says how many are in use and is raised with :meth:`ensure_heads` as the planner discovers
    options. Head 0 is the shared explore head.

    Args:
        trunk: module mapping an observation to ``[..., feature_dim]`` features.
        feature_dim: trunk output size.
        num_actions: number of primitive actions A.
        capacity: maximum number of heads (config key ``agent.network.head_capacity``).

    Example:
        >>> net = MultiHeadQNet(GridMLP((6, 5, 5)), 256, num_actions=4)
        >>> net.ensure_heads(3)
        >>> obs = torch.zeros(2, 6, 5, 5, dtype=torch.uint8)
        >>> net(obs, torch.tensor([0, 2])).shape
        torch.Size([2, 4])
    """

    def __init__(self, trunk: nn.Module, feature_dim: int, num_actions: int, capacity: int = 300):
        super().__init__()
        if feature_dim < 1 or num_actions < 1 or capacity < 1:
            raise ValueError(
                f"MultiHeadQNet: feature_dim, num_actions and capacity must be >= 1, "
                f"got {feature_dim}, {num_actions}, {capacity}"
            )
        self.trunk = trunk
        self.feature_dim = int(feature_dim)
        self.num_actions = int(num_actions)
        self.capacity = int(capacity)
        bound = 1.0 / math.sqrt(self.feature_dim)
        self.head_weight = nn.Parameter(
            torch.empty(self.capacity, self.num_actions, self.feature_dim).uniform_(-bound, bound)
        )
        self.head_bias = nn.Parameter(torch.empty(self.capacity, self.num_actions).uniform_(-bound, bound))
        # A plain int, not a buffer: target-parameter copies must not hold a stale head count.
        self.num_heads = 1
        # sparse head gradients, for a learner that reads them (DQNLearner switches it on); a
        # plain torch optimizer of your own needs the dense ones, the default
        self.sparse_head_grad = False

    def ensure_heads(self, n: int) -> None:
        """Make at least ``n`` heads available (heads ``0 .. n-1``)."""
        if n > self.capacity:
            raise ValueError(
                f"MultiHeadQNet: {n} option heads requested but the capacity is {self.capacity}; "
                f"raise the config key agent.network.head_capacity"
            )
        self.num_heads = max(self.num_heads, int(n))

    def add_head(self) -> int:
        """Allocate one more head and return its index."""
        self.ensure_heads(self.num_heads + 1)
        return self.num_heads - 1

    def forward(self, observation: torch.Tensor, option: torch.Tensor) -> torch.Tensor:
        features = self.trunk(observation)
        batch_shape = features.shape[:-1]
        if features.shape[-1] != self.feature_dim:
            raise ValueError(
                f"MultiHeadQNet: trunk gave {features.shape[-1]} features, expected feature_dim={self.feature_dim}"
            )
        if option.is_floating_point() or option.dtype == torch.bool:
            raise TypeError(f"MultiHeadQNet: option must be an integer tensor, got {option.dtype}")
        if option.shape != batch_shape:
            if option.shape == (*batch_shape, 1):
                option = option.squeeze(-1)
            else:
                raise ValueError(
                    f"MultiHeadQNet: option shape {tuple(option.shape)} does not match the observation "
                    f"batch shape {tuple(batch_shape)}"
                )
        flat_option = option.reshape(-1).long()
        if flat_option.numel():
            # one small reduction (CPU sync) instead of separate min() and max() calls
            low, high = (int(v) for v in torch.aminmax(flat_option))
            if low < 0 or high >= self.num_heads:
                limit = "capacity (agent.network.head_capacity)" if high >= self.capacity else "num_heads"
                raise IndexError(
                    f"MultiHeadQNet: option index out of range [{low}, {high}]; valid heads are "
                    f"0..{self.num_heads - 1} (num_heads={self.num_heads}, capacity={self.capacity}); "
                    f"the largest index exceeds the {limit} - call ensure_heads() first"
                )
        flat_features = features.reshape(-1, self.feature_dim)
        if self.sparse_head_grad and torch.is_grad_enabled():
            weight, bias = _GatherHeads.apply(self.head_weight, flat_option), _GatherHeads.apply(self.head_bias, flat_option)
        else:
            weight, bias = self.head_weight[flat_option], self.head_bias[flat_option]  # [N, A, F], [N, A]
        # bmm: same numbers as einsum("naf,nf->na"), without einsum's parsing (~2x faster for one sample)
        q = torch.bmm(weight, flat_features.unsqueeze(-1)).squeeze(-1) + bias
        return q.reshape(*batch_shape, self.num_actions)

    def get_extra_state(self) -> dict:
        return {"num_heads": self.num_heads}

    def set_extra_state(self, state: dict) -> None:
        self.ensure_heads(int(state["num_heads"]))
        self.num_heads = int(state["num_heads"])


def make_q_module(
    trunk: nn.Module,
    num_actions: int,
    capacity: int = 300,
    feature_dim: int | None = None,
    observation_key="observation",
    head_key="head",
    out_key="action_value",
) -> TensorDictModule:
    """Wrap a :class:`MultiHeadQNet` over ``trunk`` as a TensorDictModule.

    Reads ``observation`` and ``head`` (the Q-head index), writes ``action_value``. ``feature_dim`` defaults to the
    trunk's ``feature_dim`` attribute. The net itself is at ``module.module``.

    Example:
        >>> q = make_q_module(GridMLP((6, 5, 5)), num_actions=4, capacity=8)
    """
    if feature_dim is None:
        feature_dim = getattr(trunk, "feature_dim", None)
        if feature_dim is None:
            raise ValueError(
                f"make_q_module: {type(trunk).__name__} has no feature_dim attribute; pass feature_dim"
            )
    net = MultiHeadQNet(trunk, feature_dim, num_actions, capacity)
    return TensorDictModule(net, in_keys=[observation_key, head_key], out_keys=[out_key])


def find_multihead_nets(module: nn.Module) -> list[MultiHeadQNet]:
    """All MultiHeadQNet instances inside ``module`` (for saving/restoring head counts)."""
    return [m for m in module.modules() if isinstance(m, MultiHeadQNet)]
