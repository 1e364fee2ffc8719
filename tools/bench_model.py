#!/usr/bin/env python3
"""ONNX inference latency per tick of the daemon's model loader; prints one JSON object.

``tick`` is one :meth:`RevnmModel.inverse_all` call (the inverse of every joint in one session
run, what the controller does each tick); ``inverse.<joint>`` / ``forward.<joint>`` are the
single-joint calls. Without ``--model`` it exports untrained models (the latency does not
depend on the weights) for the machine into a temporary directory first (needs torch).

Usage: .venv/bin/python tools/bench_model.py [--model models/excavator-39t.onnx]
       [--machine excavator-39t] [--calls 5000] [--warmup 500]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
from pathlib import Path

from revnm.machine import MachineDescription, load_machine
from revnm_daemon.model import benchmark, load_model


def untrained_model(machine: MachineDescription, out_dir: Path) -> Path:
    # lazy: with --model the benchmark needs onnxruntime only
    import torch  # noqa: PLC0415

    from revnm_hil.plant import PlantParams  # noqa: PLC0415
    from revnm_tools.dataset import Recording, build_training_set  # noqa: PLC0415
    from revnm_tools.excitation import generate  # noqa: PLC0415
    from revnm_tools.export import ExportSource, export  # noqa: PLC0415
    from revnm_tools.revnm_model import JointRevNM  # noqa: PLC0415

    runs = generate(PlantParams.from_machine(machine), 4, 4.0, seed=1)
    ts = build_training_set(Recording.from_excitation(runs), seed=0)
    torch.manual_seed(0)
    models = {j: JointRevNM(len(ts.feature_names(j))) for j in ts.joints}
    path, _ = export(machine, ExportSource.from_training_set(models, ts), out_dir, samples=1000)
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--model", type=Path)
    parser.add_argument("--machine", default="excavator-39t")
    parser.add_argument("--calls", type=int, default=5000)
    parser.add_argument("--warmup", type=int, default=500)
    args = parser.parse_args()
    machine = load_machine(args.machine)
    with tempfile.TemporaryDirectory() as tmp:
        path = args.model or untrained_model(machine, Path(tmp))
        model = load_model(path, machine)
        result = benchmark(model, args.calls, args.warmup)
    print(
        json.dumps(
            {
                "model": str(args.model) if args.model else "untrained (temporary export)",
                "machine": machine.name,
                "calls": args.calls,
                "latency": result,
                "cpu": platform.processor() or platform.machine(),
                "cpus": os.cpu_count(),
                "load_average": os.getloadavg(),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
