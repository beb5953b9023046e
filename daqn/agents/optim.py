"""DeepMind's centered RMSProp (Mnih et al., 2015), with the epsilon inside the square root.

Why our own: the DQN paper's update is ``lr * g / sqrt(E[g^2] - E[g]^2 + eps)``, where
``torch.optim.RMSprop`` adds eps outside the root. Keeping eps inside also keeps the root away
from exact zeros, which matters here: the heads of options not yet discovered have zero
gradients, and ``sqrt(0)`` runs ~20x slower than ``sqrt(x > 0)`` on common CPUs, which made the
300-head network's optimizer step the most expensive part of an update.
"""
from __future__ import annotations

import torch


class CenteredRMSprop(torch.optim.Optimizer):
    """``n = a n + (1-a) g^2``; ``m = a m + (1-a) g``; ``p -= lr g / sqrt(n - m^2 + eps)``.

    Example:
        >>> opt = CenteredRMSprop(torch.nn.Linear(2, 2).parameters(), lr=2.5e-4)
    """

    def __init__(self, params, lr: float = 2.5e-4, alpha: float = 0.95, eps: float = 0.01):
        if lr <= 0 or not 0.0 <= alpha < 1.0 or eps <= 0:
            raise ValueError(f"CenteredRMSprop: need lr > 0, 0 <= alpha < 1, eps > 0; got {lr}, {alpha}, {eps}")
        super().__init__(params, {"lr": lr, "alpha": alpha, "eps": eps})

    @torch.no_grad()
    def step(self, closure=None):
        loss = None
        if closure is not None:
            with torch.enable_grad():
                loss = closure()
        for group in self.param_groups:
            lr, alpha, eps = group["lr"], group["alpha"], group["eps"]
            for p in group["params"]:
                if p.grad is None:
                    continue
                state = self.state[p]
                if not state:
                    state["square_avg"] = torch.zeros_like(p)
                    state["grad_avg"] = torch.zeros_like(p)
                sq, avg = state["square_avg"], state["grad_avg"]
                sq.mul_(alpha).addcmul_(p.grad, p.grad, value=1 - alpha)
                avg.mul_(alpha).add_(p.grad, alpha=1 - alpha)
                denom = sq.addcmul(avg, avg, value=-1).add_(eps).sqrt_()
                p.addcdiv_(p.grad, denom, value=-lr)
        return loss
