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


class Preconditioned(nn.Module):
    """A JointRevNM seen through affine maps that condition its optimisation, for training
    only: its MLPs read h standardised per column, ``(h - h_shift) / h_scale``, and T1, T2,
    T3 are ``out_scale * MLP + out_shift`` (S untouched: its clamp acts on the MLP's
    output). The min-max normalised data leave the columns off-centre and some narrow (std
    0.05-0.24 around 0.5) and the terms' targets small (std ~0.05): plain Adam then moves
    in badly scaled coordinates. :meth:`fold` writes the maps into the first and last layers
    of a plain :class:`JointRevNM` that computes the same terms: the exported model, its
    inputs and its format do not change.

    ``h_shift``, ``h_scale``: (features,); ``out_shift``, ``out_scale``: (3,) for T1-T3.
    """

    def __init__(
        self,
        inner: JointRevNM,
        h_shift: torch.Tensor,
        h_scale: torch.Tensor,
        out_shift: torch.Tensor,
        out_scale: torch.Tensor,
    ) -> None:
        super().__init__()
        if not (torch.all(h_scale > 0) and torch.all(out_scale > 0)):
            raise ValueError("the scales must be > 0")
        self.inner = inner
        self.clamp = inner.clamp
        self.register_buffer("h_shift", h_shift.float())
        self.register_buffer("h_scale", h_scale.float())
        self.register_buffer("out_shift", out_shift.float())
        self.register_buffer("out_scale", out_scale.float())

    def terms(
        self, h: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """(T1, T2, T3, S) of h in the data's units, as :meth:`JointRevNM.terms`."""
        t1, t2, t3, s = self.inner.terms((h - self.h_shift) / self.h_scale)
        a, b = self.out_scale, self.out_shift
        return a[0] * t1 + b[0], a[1] * t2 + b[1], a[2] * t3 + b[2], s

    @torch.no_grad()
    def fold(self) -> JointRevNM:
        """A plain :class:`JointRevNM` with the maps in its weights (the same terms up to
        float32 rounding; columns a term does not read keep zero weights)."""
        m = self.inner
        out = JointRevNM(m.features, m.clamp, m.term_columns)
        out.load_state_dict(m.state_dict())
        for k, term in enumerate(TERMS):
            first, last = getattr(out, term)[0], getattr(out, term)[-1]
            w = first.weight / self.h_scale  # W (h - c) / s = (W / s) h - (W / s) c
            first.bias.sub_(w @ self.h_shift)
            first.weight.copy_(w)
            if k < 3:
                last.weight.mul_(self.out_scale[k])
                last.bias.mul_(self.out_scale[k]).add_(self.out_shift[k])
        return out.eval()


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
    """(LossY, LossX): the mean squared error of the forward prediction of dx (eq 14) and of
    the inverse reconstruction of (x2, x3, u) (eq 15) (paper, "Training": both directions
    optimised). Both directions share one evaluation of the terms of h: the same values as
    ``model(...)`` and ``model.inverse(...)``, at half the cost of a training step."""
    t1, t2, t3, s = model.terms(h)
    gain = torch.exp(s)
    predicted = torch.stack((t1 + x2, t2 + x3, t3 + gain * u))  # eq 14
    loss_y = torch.mean((predicted - torch.stack(dx)) ** 2)
    # eq 15; exp(-S) (dx3 - T3) as in JointRevNM.inverse
    reconstructed = torch.stack((dx[0] - t1, dx[1] - t2, torch.exp(-s) * (dx[2] - t3)))
    loss_x = torch.mean((reconstructed - torch.stack((x2, x3, u))) ** 2)
    return loss_y, loss_x
