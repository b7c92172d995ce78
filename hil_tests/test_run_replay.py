"""`agrihil run --config V.yaml --emulate replay:LOG`: a short closed-loop recording made here
is played back, byte for byte, into the unmodified drivers, and the whole stack (fusion, LiDAR
rows, the row follower, the supervisor armed at start) runs on it. Nothing real is opened."""

from __future__ import annotations

import json
from collections import Counter

import pytest
import yaml
from closed_loop_fixtures import closed_loop, paddy, paddy_weeder
from typer.testing import CliRunner

from agrihil.cli import app
from agrihil.drivers import transport
from agrihil.logging import bagio


@pytest.mark.slow
def test_run_on_a_recording_replays_every_wire_into_the_stack(tmp_path, monkeypatch):
    v = paddy_weeder()
    closed_loop(tmp_path / "rec", paddy(tmp_path), v, 4.0)
    log = tmp_path / "rec" / "run.mcap"
    cfg = tmp_path / "weeder.yaml"
    cfg.write_text(yaml.safe_dump(v.model_dump(mode="json", exclude_none=True)))
    recorded = Counter(m.topic for m in bagio.iter_messages(log, ["/front_lidar/scan",
                                                                  "/ahrs/imu", "/gnss/fix"]))
    opened: list[str] = []
    real_open = transport.make_endpoint
    monkeypatch.setattr(transport, "make_endpoint",
                        lambda link: (opened.append(link.url.raw), real_open(link))[1])

    r = CliRunner().invoke(app, ["run", "--config", str(cfg), "--emulate", f"replay:{log}",
                                 "--record", str(tmp_path / "out")])
    assert r.exit_code == 0, r.output
    out = tmp_path / "out"
    got = Counter(m.topic for m in bagio.iter_messages(out / "replay.mcap"))
    # the drivers decode from the replayed bytes what they decoded in the recorded run
    for topic, n in recorded.items():
        assert got[topic] == n, topic
    assert opened and all(u.startswith("mem://replay-") for u in opened)  # no real wire
    # the stack ran on it: rows, the follower's requests, the supervisor's output
    assert got["/rows/lidar"] >= 30 and got["/control/request"] >= 40
    assert got["/control/steering"] >= 40
    s = json.loads((out / "summary.json").read_text())
    states = [e["state"] for e in s["safety_events"]]
    assert states[:3] == ["idle", "armed", "active"], s["safety_events"]
    assert s["figures"]["decode_errors_count"] == 0
    assert "safety" in r.output and "active" in r.output
