"""The L0 update step: sample, Double DQN + MMC loss, clipped gradient step, hard target update.

Schedule as in the DQN papers, all counted in environment frames: one gradient update every
``update_every`` frames once the replay holds ``learning_starts`` transitions, and a target
copy every ``target_update_every`` frames.
"""
from __future__ import annotations

import contextlib
import math
from collections.abc import Iterable

import torch
from torchrl.objectives import HardUpdate, LossModule

from daqn.agents.optim import CenteredRMSprop
from daqn.agents.qnet import find_multihead_nets
from daqn.errors import ConfigError

# Head stacks from this size on get sparse gradients (MultiHeadQNet.sparse_head_grad). A dense
# gradient above glibc's largest mmap threshold (32 MiB) is fresh memory every update, whose page
# faults cost more than the update's arithmetic: with the Atari preset's 2,000 heads (74 MB) an
# update took 153 ms dense against 99 ms sparse; with 300 (11 MB) dense was 2% faster, on the grid
# network (1.2 MB) 10% faster (scratch A/B of DQNLearner updates in one process, 2026-12-18).
SPARSE_HEAD_GRAD_BYTES = 32 * 2**20

OPTIMIZER_DEFAULTS = {
    # DQN (Mnih et al., 2015) RMSProp: squared-gradient decay 0.95, min squared gradient 0.01.
    "rmsprop": (CenteredRMSprop, {"alpha": 0.95, "eps": 0.01}),
    "adam": (torch.optim.Adam, {"eps": 1e-4}),
}


def make_optimizer(params: Iterable, name: str = "rmsprop", lr: float = 2.5e-4, **kw) -> torch.optim.Optimizer:
    """Build the L0 optimizer; ``kw`` overrides the defaults in :data:`OPTIMIZER_DEFAULTS`.

    Adam runs its fused kernel when every parameter is a float32 tensor on CPU or CUDA (unless
    ``fused`` or ``foreach`` is given): on one CPU core it steps the 300-head network ~5x faster
    than the default per-tensor loop, and a row with zero gradient and zero state stays exactly
    unchanged, as the head narrowing in :class:`DQNLearner` needs.

    Example:
        >>> opt = make_optimizer(torch.nn.Linear(2, 2).parameters(), "adam", lr=1e-3)
    """
    key = str(name).lower()
    if key not in OPTIMIZER_DEFAULTS:
        raise ConfigError(f"make_optimizer: unknown optimizer {name!r}; choose one of {sorted(OPTIMIZER_DEFAULTS)}")
    if lr <= 0:
        raise ValueError(f"make_optimizer: lr must be > 0, got {lr}")
    cls, defaults = OPTIMIZER_DEFAULTS[key]
    params = list(params)
    if cls is torch.optim.Adam and "fused" not in kw and "foreach" not in kw:
        tensors = [p for group in params for p in (group["params"] if isinstance(group, dict) else [group])]
        kw["fused"] = bool(tensors) and all(
            p.dtype == torch.float32 and p.device.type in ("cpu", "cuda") for p in tensors)
    return cls(params, lr=lr, **{**defaults, **kw})


def _head_parameters(loss_module, optimizer) -> list:
    """``(parameter, net)`` for the stacked head parameters the optimizer can step row-wise.

    Only for optimizers whose update of a zero-gradient, zero-state row is exactly zero:
    :class:`CenteredRMSprop`, and ``Adam`` / ``RMSprop`` without weight decay.
    """
    exact = isinstance(optimizer, CenteredRMSprop) or (
        type(optimizer) in (torch.optim.Adam, torch.optim.RMSprop)
        and all(g.get("weight_decay", 0) == 0 and not g.get("maximize", False) for g in optimizer.param_groups)
    )
    network = getattr(loss_module, "value_network", None)
    if not exact or network is None:
        return []
    in_optimizer = {id(p) for group in optimizer.param_groups for p in group["params"]}
    return [(p, net) for net in find_multihead_nets(network)
            for p in (net.head_weight, net.head_bias) if id(p) in in_optimizer]


def _aligned_rows(rows: int, param: torch.Tensor, elements: int = 64) -> int:
    """``rows`` rounded up so the narrowed view holds a multiple of ``elements`` values.

    Why: the fused Adam kernel works in 64-byte units and treats a tensor's last, partial unit
    with scalar code whose rounding differs; aligned views keep the narrowed step bit-identical
    to the full one. The extra rows are unused heads (zero gradient and state: no change).
    """
    row = max(1, param[0].numel()) if param.shape[0] else 1
    step = elements // math.gcd(elements, row)
    return min(param.shape[0], -(-rows // step) * step)


class DQNLearner:
    """Runs the L0 gradient updates as frames arrive.

    Args:
        loss_module: a loss with target parameters, e.g. :class:`daqn.agents.loss.DDQNMMCLoss`.
        optimizer: optimizer over ``loss_module``'s parameters (see :func:`make_optimizer`).
        batch_size: transitions per update.
        update_every: frames per gradient update.
        learning_starts: no update until the replay holds this many transitions.
        target_update_every: frames between two hard target copies.
        grad_clip: max global gradient norm (``None`` or 0 disables clipping).
        batch_transform: callable applied to each sampled batch before the loss (e.g. the
            :class:`~daqn.agents.relabel.OptionRelabeler`); ``None`` for none.

    Example:
        >>> learner = DQNLearner(loss, make_optimizer(loss.parameters()))  # doctest: +SKIP
        >>> stats = learner.step(replay, new_frames=4)  # doctest: +SKIP
    """

    def __init__(
        self,
        loss_module: LossModule,
        optimizer: torch.optim.Optimizer,
        batch_size: int = 32,
        update_every: int = 4,
        learning_starts: int = 5000,
        target_update_every: int = 30000,
        grad_clip: float | None = 10.0,
        batch_transform=None,
    ):
        for name, value in (("batch_size", batch_size), ("update_every", update_every),
                            ("target_update_every", target_update_every)):
            if int(value) < 1:
                raise ValueError(f"DQNLearner: {name} must be >= 1, got {value}")
        if learning_starts < 0:
            raise ValueError(f"DQNLearner: learning_starts must be >= 0, got {learning_starts}")
        self.loss_module = loss_module
        self.optimizer = optimizer
        self.batch_size = int(batch_size)
        self.update_every = int(update_every)
        self.learning_starts = int(learning_starts)
        self.target_update_every = int(target_update_every)
        self.grad_clip = grad_clip
        self.batch_transform = batch_transform
        self.target_updater = HardUpdate(loss_module, value_network_update_interval=1)
        self._params = [p for group in optimizer.param_groups for p in group["params"]]
        self._head_params = _head_parameters(loss_module, optimizer)
        for _, net in self._head_params:  # _heads_in_use reads sparse head gradients
            net.sparse_head_grad = net.head_weight.numel() * net.head_weight.element_size() >= SPARSE_HEAD_GRAD_BYTES
        self.frames = 0
        self.num_updates = 0
        self.num_target_updates = 0
        self._pending_frames = 0
        self._frames_since_target = 0

    def step(self, replay, new_frames: int) -> dict | None:
        """Account ``new_frames`` env frames and run the updates they are due.

        Frames seen while the replay is below ``learning_starts`` earn no updates (no burst of
        catch-up updates when learning starts). Updates run before the target check, and one
        call copies the target at most once.

        Args:
            replay: anything with ``len()`` and ``sample(batch_size) -> TensorDict``.
            new_frames: frames collected since the last call.

        Returns:
            ``{"loss", "q_mean", "grad_norm", "updates"}`` averaged over this call's updates, or
            ``None`` when no update ran.

        Raises:
            FloatingPointError: the loss was NaN or infinite (parameters are left untouched).
        """
        if int(new_frames) != new_frames or new_frames < 0:
            raise ValueError(f"DQNLearner.step: new_frames must be a non-negative int, got {new_frames}")
        new_frames = int(new_frames)
        self.frames += new_frames
        self._frames_since_target += new_frames
        stats = None
        if len(replay) >= self.learning_starts:
            self._pending_frames += new_frames
            num = self._pending_frames // self.update_every
            self._pending_frames -= num * self.update_every
            if num:
                stats = self._run_updates(replay, num)
        if self._frames_since_target >= self.target_update_every:
            self.target_updater.step()
            self.num_target_updates += 1
            self._frames_since_target %= self.target_update_every
        return stats

    def _run_updates(self, replay, num: int) -> dict:
        totals = {"loss": 0.0, "q_mean": 0.0, "grad_norm": 0.0}
        for _ in range(num):
            batch = replay.sample(self.batch_size)
            if self.batch_transform is not None:
                batch = self.batch_transform(batch)
            out = self.loss_module(batch)
            loss = out["loss"]
            if not torch.isfinite(loss):
                raise FloatingPointError(
                    f"DQNLearner: non-finite L0 loss ({loss.item()}) at update {self.num_updates}, "
                    f"frame {self.frames}; keep the last good checkpoint"
                )
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            with self._heads_in_use():
                if self.grad_clip:
                    grad_norm = self._clip_gradients()
                else:
                    grad_norm = math.sqrt(sum(float(p.grad.pow(2).sum()) for p in self._params if p.grad is not None))
                self.optimizer.step()
            self.num_updates += 1
            priority_key = getattr(self.loss_module.tensor_keys, "priority", None)
            if hasattr(replay, "update_tensordict_priority") and priority_key in batch.keys(True):
                replay.update_tensordict_priority(batch)
            totals["loss"] += loss.item()
            totals["q_mean"] += float(out.get("q_mean", torch.tensor(0.0)))
            totals["grad_norm"] += grad_norm
        stats = {k: v / num for k, v in totals.items()}
        stats["updates"] = num
        return stats

    def _clip_gradients(self) -> float:
        """``clip_grad_norm_`` that skips its multiply by 1.0 when the norm is under the limit.

        Same total norm (over all gradients) and bit-identical gradients; saves one pass over
        every gradient in the common unclipped case.
        """
        grads = [p.grad for p in self._params if p.grad is not None]
        total = torch.nn.utils.get_total_norm(grads, 2.0)
        if bool(self.grad_clip / (total + 1e-6) < 1.0):  # torch's clip_coef, in its dtype
            torch.nn.utils.clip_grads_with_norm_(self._params, self.grad_clip, total)
        return float(total)

    @contextlib.contextmanager
    def _heads_in_use(self):
        """Clip and step over only the option heads in use (rows ``0 .. num_heads-1``).

        Why: the stacked head parameters hold ``head_capacity`` heads (300; 2,000 on Atari), most
        not yet discovered, and an elementwise pass over all of them was ~40% of an update. Unused
        heads are never selected, so their gradient and optimizer state are exactly zero and the
        optimizers listed in :func:`_head_parameters` leave them unchanged: stepping the first
        ``num_heads`` rows gives bit-identical parameters and state. Inside the block the head
        parameters, their gradients (made dense from the nets' sparse ones, only those rows) and
        state are narrowed views; they are restored after it.
        """
        narrowed = []
        try:
            with torch.no_grad():
                for param, net in self._head_params:
                    grad = param.grad
                    if grad is None:
                        continue
                    state = self.optimizer.state.get(param)
                    rows = _aligned_rows(net.num_heads, param)
                    if not state or rows >= param.shape[0]:  # first step (lazy state init) or every head in use
                        rows = param.shape[0]
                    if grad.is_sparse:
                        grad = grad.coalesce()
                        dense = torch.zeros((rows, *param.shape[1:]), dtype=grad.dtype, device=grad.device)
                        dense.index_copy_(0, grad.indices()[0], grad.values())
                    elif rows == param.shape[0]:
                        continue  # a dense gradient over every row: the plain step
                    else:
                        dense = grad[:rows]
                    if rows < param.shape[0]:
                        full_state = {k: v for k, v in state.items() if torch.is_tensor(v) and v.shape == param.shape}
                        narrowed.append((param, param.data, full_state))
                        param.data = param.data[:rows]
                        for k, v in full_state.items():
                            state[k] = v[:rows]
                    param.grad = dense
            yield
        finally:
            for param, data, full_state in narrowed:
                param.data = data
                param.grad = None  # the narrowed one no longer fits; the next backward makes a new one
                self.optimizer.state[param].update(full_state)

    @torch.no_grad()
    def copy_head(self, src: int, dst: int) -> None:
        """Head ``dst`` becomes a copy of head ``src``, online and target parameters alike.

        ``dst``'s optimizer state is left as it is: zero for a head that was never trained.
        """
        seen = set()
        for name, tensor in (*self.loss_module.named_parameters(), *self.loss_module.named_buffers()):
            if name.endswith(("head_weight", "head_bias")) and tensor.data_ptr() not in seen:
                seen.add(tensor.data_ptr())
                tensor[dst] = tensor[src]
        if not seen:
            raise ValueError("DQNLearner.copy_head: the loss module holds no multi-head parameters")

    def state_dict(self) -> dict:
        """Everything needed to resume: loss (online + target params), optimizer, counters."""
        nets = find_multihead_nets(self.loss_module.value_network)
        return {
            "loss_module": self.loss_module.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "target_updater": self.target_updater.state_dict(),
            "num_heads": [net.num_heads for net in nets],
            "frames": self.frames,
            "num_updates": self.num_updates,
            "num_target_updates": self.num_target_updates,
            "pending_frames": self._pending_frames,
            "frames_since_target": self._frames_since_target,
        }

    @staticmethod
    def _grown(saved: dict, current: dict) -> dict:
        """``saved`` with each head tensor padded by ``current``'s rows beyond the saved capacity."""
        out = dict(saved)
        for key, value in saved.items():
            now = current.get(key)
            if not (key.endswith(("head_weight", "head_bias")) and torch.is_tensor(value) and now is not None):
                continue
            if value.shape[1:] != now.shape[1:] or value.shape[0] > now.shape[0]:
                raise ValueError(
                    f"DQNLearner.load_state_dict: checkpoint {key} has shape {tuple(value.shape)}, this "
                    f"learner {tuple(now.shape)}; head_capacity can only grow on resume "
                    f"(agent.network.head_capacity >= {value.shape[0]}) and the rest of the network must match"
                )
            if value.shape[0] < now.shape[0]:
                out[key] = torch.cat([value.to(now.dtype), now[value.shape[0]:].detach().clone()])
        return out

    def _grown_optimizer(self, saved: dict) -> dict:
        """Optimizer state with zero rows added where a head parameter grew (see ``_grown``)."""
        shapes = [p.shape for group in self.optimizer.param_groups for p in group["params"]]

        def pad(value, shape):
            short = (torch.is_tensor(value) and value.dim() == len(shape) > 0
                     and value.shape[1:] == shape[1:] and value.shape[0] < shape[0])
            return torch.cat([value, value.new_zeros((shape[0] - value.shape[0], *shape[1:]))]) if short else value

        state = {index: {k: pad(v, shapes[index]) for k, v in entry.items()} if index < len(shapes) else entry
                 for index, entry in saved["state"].items()}
        return {**saved, "state": state}

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict`; a larger ``head_capacity`` than the checkpoint's is allowed.

        Why: a long run can outgrow its heads (the capacity error says so), and restarting it
        from zero would waste days. The saved heads fill the first rows; the added rows keep
        this learner's fresh initialisation and start with zero optimizer state, exactly like a
        head that was never used.
        """
        state = {**state, "loss_module": self._grown(state["loss_module"], self.loss_module.state_dict()),
                 "optimizer": self._grown_optimizer(state["optimizer"])}
        self.loss_module.load_state_dict(state["loss_module"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.target_updater.load_state_dict(state["target_updater"])
        nets = find_multihead_nets(self.loss_module.value_network)
        if len(nets) != len(state["num_heads"]):
            raise ValueError(
                f"DQNLearner.load_state_dict: checkpoint has {len(state['num_heads'])} multi-head nets, "
                f"this learner has {len(nets)}"
            )
        for net, n in zip(nets, state["num_heads"]):
            net.ensure_heads(n)
            net.num_heads = n
        self.frames = state["frames"]
        self.num_updates = state["num_updates"]
        self.num_target_updates = state["num_target_updates"]
        self._pending_frames = state["pending_frames"]
        self._frames_since_target = state["frames_since_target"]
