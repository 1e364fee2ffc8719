"""The RevNM plant model of one joint (eq 13-15), in PyTorch: forward and inverse from one set
of weights.

    forward (eq 14):  dx1 = T1(h) + x2,   dx2 = T2(h) + x3,   dx3 = T3(h) + exp(S(h)) u
    inverse (eq 15):  x2 = dx1 - T1(h),   x3 = dx2 - T2(h),   u = exp(-S(h)) (dx3 - T3(h))

T1, T2, T3 and the MLP inside S are multilayer perceptrons with two hidden layers of 64 ReLU
units (paper, "Training"); S = clamp * atan(MLP(h)) bounds the multiplicative term, so
exp(S) stays in [exp(-clamp pi/2), exp(clamp pi/2)] and the inverse never divides by ~0.
``h`` is the joint's state set (see :mod:`revnm_tools.dataset`); it must not contain the
quantities the inverse solves for in the same instant (u(t)), which keeps the inverse exact:
for the same h, forward(inverse(target)) == target up to floating-point rounding.

All quantities are in the normalised units of the training set (min-max to (0, 1)).
Workstation only: the controller runs the exported ONNX graph, never torch.
"""

from __future__ import annotations

import math

import torch
from torch import nn

HIDDEN = 64
"""Units per hidden layer (paper: two hidden layers of 64)."""


def mlp(inputs: int, hidden: int = HIDDEN) -> nn.Sequential:
    """Two hidden ReLU layers, one output."""
    return nn.Sequential(
        nn.Linear(inputs, hidden),
        nn.ReLU(),
        nn.Linear(hidden, hidden),
        nn.ReLU(),
        nn.Linear(hidden, 1),
    )


class JointRevNM(nn.Module):
    """RevNM of one joint: eq 14 (:meth:`forward`) and eq 15 (:meth:`inverse`).

    ``features``: the length of h; ``clamp``: the soft clamp of S (paper's ``clamp``).
    Tensors are (batch,) for x2, x3, u and the derivatives, (batch, features) for h.
    """

    def __init__(
        self, features: int, clamp: float = 1.0, term_columns: dict[str, list[int]] | None = None
    ) -> None:
        super().__init__()
        if features < 1 or not clamp > 0.0:
            raise ValueError("features must be >= 1 and clamp > 0")
        self.features = features
        self.clamp = float(clamp)
        self.t1 = mlp(features)
        self.t2 = mlp(features)
        self.t3 = mlp(features)
        self.s = mlp(features)
        self.term_columns = None if term_columns is None else _restrict(self, term_columns)

    def terms(
        self, h: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """(T1, T2, T3, S) of h, each (batch,)."""
        s = self.clamp * torch.atan(self.s(h)[:, 0])
        return self.t1(h)[:, 0], self.t2(h)[:, 0], self.t3(h)[:, 0], s

    def forward(  # eq 14
        self, h: torch.Tensor, x2: torch.Tensor, x3: torch.Tensor, u: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(dx1, dx2, dx3): the prediction of the state derivatives for input u."""
        t1, t2, t3, s = self.terms(h)
        return t1 + x2, t2 + x3, t3 + torch.exp(s) * u

    def inverse(  # eq 15
        self, h: torch.Tensor, dx1: torch.Tensor, dx2: torch.Tensor, dx3: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(x2, x3, u): the states and the input that produce the derivatives dx."""
        t1, t2, t3, s = self.terms(h)
        return dx1 - t1, dx2 - t2, torch.exp(-s) * (dx3 - t3)

    @property
    def gain_range(self) -> tuple[float, float]:
        """The range of exp(S): the input gain the model can express."""
        bound = self.clamp * math.pi / 2
        return math.exp(-bound), math.exp(bound)


TERMS = ("t1", "t2", "t3", "s")


def _restrict(model: JointRevNM, term_columns: dict[str, list[int]]) -> dict[str, list[int]]:
    """Let each term read only its columns of h: the first layer's weights of the others are
    zero and their gradients masked, so they stay exactly zero under Adam (no weight decay)
    and the exported graph needs nothing special (:class:`revnm_tools.dataset.StateSet`)."""
    out = {}
    for term in TERMS:
        cols = sorted(set(term_columns.get(term, range(model.features))))
        if not cols or cols[0] < 0 or cols[-1] >= model.features:
            raise ValueError(f"columns of {term} must be in 0..{model.features - 1}, got {cols}")
        out[term] = cols
        if len(cols) == model.features:
            continue
        first = getattr(model, term)[0]
        mask = torch.zeros(model.features)
        mask[cols] = 1.0
        with torch.no_grad():
            first.weight.mul_(mask)
        first.weight.register_hook(lambda grad, m=mask: grad * m)
    return out


def bidirectional_losses(
    model: JointRevNM,
    h: torch.Tensor,
    x2: torch.Tensor,
    x3: torch.Tensor,
    u: torch.Tensor,
    dx: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
) -> tuple[torch.Tensor, torch.Tensor]:
    """(LossY, LossX): the mean squared error of the forward prediction of dx and of the
    inverse reconstruction of (x2, x3, u) (paper, "Training": both directions optimised)."""
    predicted = torch.stack(model(h, x2, x3, u))
    loss_y = torch.mean((predicted - torch.stack(dx)) ** 2)
    reconstructed = torch.stack(model.inverse(h, *dx))
    loss_x = torch.mean((reconstructed - torch.stack((x2, x3, u))) ** 2)
    return loss_y, loss_x
