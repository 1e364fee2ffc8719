"""The hybrid's three ways to the model's T and S (issue 13) give the same commands: the flat
batch-2 run (terms_pair_flat), the batch-2 run of two lists (terms_pair), and one run per
history (terms_all), tick for tick in the daemon's loop with the shipped model."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import yaml

from revnm.control import Ready
from revnm.protocol import CabLink, StatusBits
from revnm_daemon.config import EXAMPLE_CONFIG, OPTIONS, build_config, resolve
from revnm_daemon.service import DaemonService

TUNED = EXAMPLE_CONFIG.parent / "tuned"


class _Only:
    """The model with only some of its methods (what an older or another model offers)."""

    def __init__(self, model: Any, *names: str) -> None:
        self.joints, self.meta = model.joints, model.meta
        for name in names:
            setattr(self, name, getattr(model, name))


def _commands(tmp: Path, only: tuple[str, ...] | None) -> list[tuple[float, ...]]:
    config = yaml.safe_load(EXAMPLE_CONFIG.read_text())
    config["control"]["controller"] = yaml.safe_load((TUNED / "hybrid.yaml").read_text())[
        "controller"
    ]
    config["watchdog"] = 1e6
    path = tmp / "hybrid.yaml"
    path.write_text(yaml.safe_dump(config, sort_keys=False))
    svc = DaemonService(resolve(build_config({o.name: None for o in OPTIONS}, {}, str(path))))
    loop = svc.control
    controller = loop.controller
    if only is not None:
        controller.set_model(_Only(controller.model, *only))
    loop.handle(Ready())
    joints = svc.joints
    cab = CabLink(joints, 11, watchdog=1e9)
    link = svc.link
    rng = np.random.default_rng(2)
    q = np.array([0.1, -1.7])
    out = []
    for k in range(260):
        t = k * 0.05
        target = loop.plan.sample(loop.clock.tau).q if loop.plan is not None else q
        q = q + 0.35 * (target - q) + rng.normal(0.0, 3e-4, q.size)
        u_now = cab.valve_command
        datagram = cab.state_datagram(
            t=t,
            q={j: float(q[i]) for i, j in enumerate(joints)},
            p={j: (8e6 + 4e6 * u_now[j], 6e6 - 3e6 * u_now[j]) for j in joints},
            pump=(2.5e7, 0.5),
            u=dict(u_now),
            status=int(StatusBits.OPERATOR_ENABLE),
            now=t,
        )
        for event in link.receive_datagram(datagram, t):
            if type(event).__name__ != "StateAccepted":
                loop.handle(event)
                continue
            tick = loop.on_state(event)
            cab.receive_datagram(link.command_for(event.state, tick.mode, tick.u, t), t + 0.001)
            if tick.output is not None:
                out.append((*tick.output.u.tolist(), *tick.output.components["inversion"].tolist()))
    return out


def test_the_three_model_paths_give_the_same_commands(tmp_path: Path) -> None:
    flat = _commands(tmp_path, None)
    assert len(flat) > 150 and any(x != 0.0 for row in flat for x in row[2:])  # it inverted
    assert _commands(tmp_path, ("terms_pair", "terms_all")) == flat
    assert _commands(tmp_path, ("terms_all",)) == flat
