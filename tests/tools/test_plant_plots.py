"""The plant demo writes its three figures and reports the physics it shows."""

from __future__ import annotations

from pathlib import Path

import pytest

from revnm_tools.plant_plots import main


def test_demo_writes_pngs_and_summary(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    main(["--out", str(tmp_path)])
    for name in ("step_responses.png", "dead_zone_hysteresis.png", "start_phase.png"):
        data = (tmp_path / name).read_bytes()
        assert data.startswith(b"\x89PNG") and len(data) > 10_000
    pairs = (line.rsplit(maxsplit=1) for line in capsys.readouterr().out.splitlines()[1:])
    lines = {key.strip(): value for key, value in pairs}
    assert float(lines["boom_loop_height_at_u=0.6"]) == pytest.approx(0.05, abs=1e-3)
    assert 0.05 <= float(lines["start_phase_s (boom below 10 % of its final rate)"]) <= 0.6
    assert float(lines["boom_rate_deg_s_at_u=+1.0"]) > float(lines["boom_rate_deg_s_at_u=+0.4"])
