"""The RevNM model in the daemon: the ``model`` option, loading before READY, the hybrid
controller on the shipped model, and deploys swapped in off the tick (real ONNX files)."""

from __future__ import annotations

import asyncio
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from revnm.config import ConfigError
from revnm.control.hybrid import HybridController
from revnm.machine import load_machine
from revnm_daemon.config import EXAMPLE_CONFIG, OPTIONS, SHIPPED_MODELS, build_config, resolve
from revnm_daemon.model import load_model
from revnm_daemon.service import DaemonService
from revnm_tools.closed_loop import ClosedLoopSession, read_telemetry

MACHINE = load_machine()
SHIPPED_MODEL = SHIPPED_MODELS / f"{MACHINE.name}.onnx"
HYBRID = {"kind": "hybrid", "kp": {"boom": 20.0, "arm": 15.0}, "kd": {"boom": 0.2, "arm": 0.1}}


def _config(tmp_path: Path, *, controller: dict | None = None, **top: object) -> Path:
    data = yaml.safe_load(EXAMPLE_CONFIG.read_text())
    if controller is not None:
        data["control"]["controller"] = controller
    data.update(top)
    path = tmp_path / "daemon.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _resolve(path: Path, **cli: str):
    values = {o.name: None for o in OPTIONS} | cli
    return resolve(build_config(values, {}, str(path)))


def test_the_default_model_is_shipped_and_fits_the_machine() -> None:
    assert SHIPPED_MODEL.is_file(), "the default model is part of the package"
    model = load_model(SHIPPED_MODEL, MACHINE)
    assert model.form == "discrete" and model.joints == MACHINE.joint_names
    # terms_all gives the T and S the inverse uses
    norm = model.meta["normalisation"]
    h = [
        0.5 * (np.array(norm[f"{j}.h"]["min"]) + np.array(norm[f"{j}.h"]["max"]))
        for j in model.joints
    ]
    t, s = model.terms_all(h)
    t, s = t.copy(), s.copy()
    for i, (_, t_inv, s_inv) in enumerate(model.inverse_all(h, [np.zeros(3)] * 2)):
        np.testing.assert_allclose(t[i], t_inv, rtol=1e-6)
        assert s[i] == pytest.approx(s_inv, rel=1e-6)


def test_hybrid_runs_on_the_default_model_and_needs_one(tmp_path: Path) -> None:
    settings = _resolve(_config(tmp_path, controller=HYBRID))
    assert isinstance(settings.control.controller, HybridController)
    assert settings.model_slot is not None and settings.model_path == SHIPPED_MODEL
    with pytest.raises(ConfigError, match="needs the RevNM model"):
        _resolve(_config(tmp_path, controller=HYBRID, model=None))
    # the PD baselines run without a model
    assert _resolve(_config(tmp_path, model="none")).model_slot is None


def test_a_bad_model_file_is_refused_at_start_naming_file_and_reason(tmp_path: Path) -> None:
    bad = tmp_path / "broken.onnx"
    bad.write_bytes(b"not an onnx file")
    with pytest.raises(ConfigError) as info:
        _resolve(_config(tmp_path, model=str(bad)))
    assert "broken.onnx" in str(info.value) and "not a valid ONNX model" in str(info.value)
    other = tmp_path / "missing.onnx"
    with pytest.raises(ConfigError, match=r"missing\.onnx.*unreadable"):
        _resolve(_config(tmp_path, model=str(other)))
    # the program: exit 2 and the reason on stderr, before anything is bound
    proc = subprocess.run(
        [sys.executable, "-m", "revnm_daemon.cli", "--config", str(_config(tmp_path)),
         "--model", str(bad), "--listen", "127.0.0.1:0"],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert proc.returncode == 2 and "broken.onnx" in proc.stderr


async def test_a_deploy_is_swapped_in_off_the_tick_and_a_bad_one_keeps_the_model(
    tmp_path: Path,
) -> None:
    deployed = tmp_path / "models" / f"{MACHINE.name}.onnx"
    deployed.parent.mkdir()
    shutil.copy(SHIPPED_MODEL, deployed)
    path = _config(tmp_path, controller=HYBRID, model=str(deployed), model_refresh=0.05)
    settings = _resolve(path, listen="127.0.0.1:0")
    service = DaemonService(settings)
    await service.start()
    try:
        controller = settings.control.controller
        first = controller.model
        await asyncio.sleep(0.3)  # several refresh checks of the unchanged file: no swap
        assert controller.model is first and not service.counters["model_deployed"]

        def deploy(data: bytes) -> None:  # as tools/export_onnx.py does: temp + rename
            tmp = deployed.with_suffix(".tmp")
            tmp.write_bytes(data)
            os.replace(tmp, deployed)

        deploy(b"garbage")
        async with asyncio.timeout(10):
            while not service.counters["model_rejected"]:
                await asyncio.sleep(0.02)
        assert controller.model is first
        deploy(SHIPPED_MODEL.read_bytes())
        async with asyncio.timeout(10):
            while not service.counters["model_deployed"]:
                await asyncio.sleep(0.02)
        assert controller.model is not first and controller.model is settings.model_slot.model
    finally:
        service.stop("test")


async def test_the_hybrid_controller_drives_the_bench_rig_to_done(tmp_path: Path) -> None:
    async with ClosedLoopSession(tmp_path, controller=HYBRID) as session:
        await session.wait_for_state(session.daemons[0], "done", timeout=120)
        daemon = session.daemons[0]
        events = daemon.events("model loaded")
        assert events and events[0]["path"].endswith(f"{MACHINE.name}.onnx")
    tel = read_telemetry(session.telemetry())
    running = tel["state"] == "running"
    assert running.sum() > 300
    # the inversion term ran (not PD alone), and the observer's residual is logged
    assert np.abs(tel["inversionboom"][running]).max() > 0.0
    assert np.isfinite(tel["model_residualboom"][running]).mean() > 0.9
    assert np.all(tel["model_faultboom"][running] == 0.0)
