"""Plots of the emulated machine: step responses, the dead-zone/hysteresis loop and the
pump's start phase, as PNG files; and a printed summary. The demo of the plant.

Usage: revnm-plant-demo [--machine excavator-39t] [--out out/plant]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display on a controller or CI machine
import matplotlib.pyplot as plt
import numpy as np

from revnm.machine import load_machine
from revnm_hil.plant import PlantParams, PlantState, advance, initial_state

Q0 = np.array([0.2, -1.8])  # rad


def _simulate(
    params: PlantParams, state: PlantState, commands: np.ndarray
) -> dict[str, np.ndarray]:
    rows: dict[str, list] = {k: [] for k in ("t", "q", "qd", "spool", "disp", "supply", "p")}
    for u in commands:
        state = advance(params, state, u)
        rows["t"].append(state.time)
        rows["q"].append(state.q[0].copy())
        rows["qd"].append(state.qd[0].copy())
        rows["spool"].append(state.spool[0].copy())
        rows["disp"].append(state.displacement[0])
        rows["supply"].append(state.supply[0])
        rows["p"].append(state.p[0].copy())
    return {k: np.array(v) for k, v in rows.items()}


def step_responses(params: PlantParams, out: Path) -> dict[str, float]:
    n = round(4.0 / params.period)
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    summary = {}
    for col, (joint, sign) in enumerate([(0, 1.0), (1, -1.0)]):
        for level in (0.4, 0.6, 0.8, 1.0):
            u = np.zeros((n, 2))
            u[round(0.5 / params.period) :, joint] = sign * level
            r = _simulate(params, initial_state(params, Q0), u)
            name = params.machine.joint_names[joint]
            axes[0, col].plot(
                r["t"], np.degrees(r["q"][:, joint] - Q0[joint]), label=f"u = {sign * level:+.1f}"
            )
            axes[1, col].plot(
                r["t"], np.degrees(r["qd"][:, joint]), label=f"u = {sign * level:+.1f}"
            )
            summary[f"{name}_rate_deg_s_at_u={sign * level:+.1f}"] = float(
                np.degrees(r["qd"][-1, joint])
            )
        axes[0, col].set_title(f"{params.machine.joint_names[joint]}: step at t = 0.5 s")
        axes[0, col].set_ylabel("joint angle change, deg")
        axes[1, col].set_ylabel("joint rate, deg/s")
        axes[1, col].set_xlabel("t, s")
        axes[0, col].legend(fontsize=8)
        for ax in axes[:, col]:
            ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "step_responses.png", dpi=110)
    plt.close(fig)
    return summary


def dead_zone_hysteresis(params: PlantParams, out: Path) -> dict[str, float]:
    """Slow triangle sweeps of each valve command: settled spool position against command."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    sweep = np.concatenate(
        [np.linspace(0, 1, 101), np.linspace(1, -1, 201), np.linspace(-1, 0, 101)]
    )
    widths = {}
    for joint, ax in enumerate(axes):
        state = initial_state(params, Q0)
        spool = []
        for value in sweep:
            u = np.zeros(2)
            u[joint] = value
            state = advance(params, state.with_values(q=Q0, qd=np.zeros(2)), u, steps=80)
            spool.append(state.spool[0, joint])
        spool = np.array(spool)
        ax.plot(sweep, spool, lw=1.5)
        ax.axvspan(
            params.dead_left[joint],
            params.dead_right[joint],
            color="0.85",
            label="dead-zone [D_l, D_r]",
        )
        name = params.machine.joint_names[joint]
        d_l, d_r = params.dead_left[joint], params.dead_right[joint]
        d_w = params.hysteresis_width[joint]
        ax.set_title(f"{name}: eq 10, dead-zone {d_l:+.2f}..{d_r:+.2f}, D_w = {d_w:.2f}")
        ax.set_xlabel("valve command u")
        ax.set_ylabel("spool position y_v (settled)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        up = np.interp(0.6, sweep[:101], spool[:101])
        down = np.interp(0.6, sweep[101:302][::-1], spool[101:302][::-1])
        widths[f"{name}_loop_height_at_u=0.6"] = float(down - up)
    fig.tight_layout()
    fig.savefig(out / "dead_zone_hysteresis.png", dpi=110)
    plt.close(fig)
    return widths


def start_phase(params: PlantParams, out: Path) -> dict[str, float]:
    """A boom step from rest with the pump at standby, against a pump that responds at once."""
    n = round(2.0 / params.period)
    u = np.zeros((n, 2))
    k0 = round(0.25 / params.period)
    u[k0:, 0] = 0.7
    slow = _simulate(params, initial_state(params, Q0), u)
    instant = params.with_changes(
        control_factor=1.0, displacement_rate=1e9, control_band=(0.0, 1.0)
    )
    fast = _simulate(instant, initial_state(instant, Q0), u)
    # the start phase ends when the boom reaches 10 % of its final rate
    moving = slow["qd"][:, 0] > 0.1 * slow["qd"][-1, 0]
    t_move = float(slow["t"][np.argmax(moving)] - slow["t"][k0 - 1])
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    a1.plot(slow["t"], np.degrees(slow["q"][:, 0] - Q0[0]), label="NFC pump from standby")
    a1.plot(fast["t"], np.degrees(fast["q"][:, 0] - Q0[0]), "--", label="pump responding at once")
    a1.set_ylabel("boom angle change, deg")
    a1.axvspan(
        slow["t"][k0 - 1], slow["t"][k0 - 1] + t_move, color="gold", alpha=0.4, label="start phase"
    )
    a1.legend()
    a1.grid(alpha=0.3)
    a2.plot(slow["t"], slow["disp"], label="swashplate displacement (fraction)")
    a2.plot(slow["t"], slow["supply"] / params.relief_pressure, label="supply pressure / P_s")
    a2.plot(slow["t"], u[:, 0], ":", label="boom command u")
    a2.axvspan(slow["t"][k0 - 1], slow["t"][k0 - 1] + t_move, color="gold", alpha=0.4)
    a2.set_xlabel("t, s")
    a2.legend()
    a2.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "start_phase.png", dpi=110)
    plt.close(fig)
    return {"start_phase_s (boom below 10 % of its final rate)": t_move}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--machine", default="excavator-39t", help="machine name or YAML path")
    parser.add_argument("--out", type=Path, default=Path("out/plant"), help="folder for the PNGs")
    args = parser.parse_args(argv)
    params = PlantParams.from_machine(load_machine(args.machine))
    args.out.mkdir(parents=True, exist_ok=True)
    summary = {}
    summary |= step_responses(params, args.out)
    summary |= dead_zone_hysteresis(params, args.out)
    summary |= start_phase(params, args.out)
    print(f"machine {params.machine.name}: plots in {args.out}/")
    for key, value in summary.items():
        print(f"  {key:55s} {value:8.3f}")


if __name__ == "__main__":
    main()
