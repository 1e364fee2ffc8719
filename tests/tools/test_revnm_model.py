"""The RevNM joint model: eq 14 and eq 15 from one set of weights, exactly inverse."""

from __future__ import annotations

import math

import pytest
import torch

from revnm_tools.revnm_model import JointRevNM, bidirectional_losses


@pytest.fixture
def model() -> JointRevNM:
    torch.manual_seed(0)
    return JointRevNM(features=9, clamp=1.0)


def test_forward_of_inverse_reproduces_the_target(model: JointRevNM) -> None:
    """Issue 5's exactness check: 10^4 random inputs, 1e-5 in normalised units."""
    generator = torch.Generator().manual_seed(1)
    h = torch.rand(10_000, 9, generator=generator)
    target = tuple(torch.rand(10_000, generator=generator) for _ in range(3))
    with torch.no_grad():
        x2, x3, u = model.inverse(h, *target)
        again = model(h, x2, x3, u)
    for reproduced, wanted in zip(again, target, strict=True):
        assert torch.max(torch.abs(reproduced - wanted)).item() <= 1e-5


def test_inverse_of_forward_recovers_the_input(model: JointRevNM) -> None:
    generator = torch.Generator().manual_seed(2)
    h = torch.rand(1000, 9, generator=generator)
    x2, x3, u = (torch.rand(1000, generator=generator) for _ in range(3))
    with torch.no_grad():
        back = model.inverse(h, *model(h, x2, x3, u))
    for got, wanted in zip(back, (x2, x3, u), strict=True):
        assert torch.max(torch.abs(got - wanted)).item() <= 1e-5


def test_gain_is_soft_clamped(model: JointRevNM) -> None:
    low, high = model.gain_range
    assert low == pytest.approx(math.exp(-math.pi / 2)) and high == pytest.approx(
        math.exp(math.pi / 2)
    )
    with torch.no_grad():
        for layer in model.s:
            if isinstance(layer, torch.nn.Linear):
                layer.weight.mul_(1e3)  # drive the MLP inside S far out
        s = model.terms(torch.rand(256, 9) * 10)[3]
    gain = torch.exp(s).double()
    assert torch.all(gain >= low * (1 - 1e-6)) and torch.all(gain <= high * (1 + 1e-6))
    assert gain.max().item() > 0.99 * high  # the clamp, not the weights, bounds it


def test_bidirectional_training_fits_a_known_affine_plant() -> None:
    """dx3 = f(h) + g(h) u with g > 0: two hundred Adam steps bring both losses down."""
    torch.manual_seed(3)
    model = JointRevNM(features=3, clamp=1.0)
    generator = torch.Generator().manual_seed(4)
    # 1024 points and 200 steps (were 4096 and 400, same bounds): loss_y falls to 2e-4 and
    # loss_x to 3e-4 of the first loss (bound 0.02), loss_y to 3e-5 (bound 1e-3)
    h = torch.rand(1024, 3, generator=generator)
    x2, x3, u = h[:, 1], h[:, 2], torch.rand(1024, generator=generator)
    dx = (
        x2 + 0.1 * h[:, 0],
        x3 - 0.2 * h[:, 0],
        0.3 * torch.sin(3 * h[:, 0]) + (0.5 + h[:, 1]) * u,
    )
    optimiser = torch.optim.Adam(model.parameters(), lr=3e-3)
    first = None
    for _ in range(200):
        loss_y, loss_x = bidirectional_losses(model, h, x2, x3, u, dx)
        loss = loss_y + loss_x
        first = first if first is not None else loss.item()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    loss_y, loss_x = bidirectional_losses(model, h, x2, x3, u, dx)
    assert loss_y.item() < 0.02 * first and loss_x.item() < 0.02 * first
    assert loss_y.item() < 1e-3


def test_terms_read_only_their_columns_and_stay_so_in_training() -> None:
    """A wider set for T1 alone (StateSet.t1): T2, T3 and S ignore the extra columns, before
    and after training, and the inverse is still exact."""
    torch.manual_seed(0)
    base, features = [0, 1, 2, 3], 7
    model = JointRevNM(
        features, 1.0, {"t1": list(range(features)), "t2": base, "t3": base, "s": base}
    )
    generator = torch.Generator().manual_seed(2)
    h = torch.rand(512, features, generator=generator)
    x2, x3, u = (torch.rand(512, generator=generator) for _ in range(3))
    target = tuple(torch.rand(512, generator=generator) for _ in range(3))
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    for _ in range(20):
        loss_y, loss_x = bidirectional_losses(model, h, x2, x3, u, target)
        opt.zero_grad()
        (loss_y + loss_x).backward()
        opt.step()
    for term in ("t2", "t3", "s"):
        assert torch.count_nonzero(getattr(model, term)[0].weight[:, 4:]) == 0
    assert torch.count_nonzero(model.t1[0].weight[:, 4:]) > 0
    other = h.clone()
    other[:, 4:] = torch.rand(512, 3, generator=generator)
    with torch.no_grad():
        a, b = model.terms(h), model.terms(other)
        assert not torch.equal(a[0], b[0])  # T1 reads them
        for i in (1, 2, 3):
            assert torch.equal(a[i], b[i])
        back = model(h, *model.inverse(h, *target))
    for reproduced, wanted in zip(back, target, strict=True):
        assert torch.max(torch.abs(reproduced - wanted)).item() <= 1e-5
    with pytest.raises(ValueError, match="columns of t2"):
        JointRevNM(features, 1.0, {"t2": [0, 9]})
