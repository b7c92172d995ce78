"""Timestamp accuracy of every simulated device: decoded stamps against the true acquisition
times the simulator handed to the emulators.

The emulators put their own device clocks on the wire (Hokuyo 24-bit ms counter, Xsens
SampleTimeFine, GNSS UTC, camera device clock); the drivers turn those back into stack time.
``StampCheck`` subscribes to each sensor's decoded topic and, at the end of a run, matches
every decoded stamp to the nearest true one: the signed mean says how far a driver's clock
model is off, the median/p95 of the absolute error how well it tracks. These are the
clock-sync figures of ``agrihil demo``'s summary.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agrihil.runtime import Component

TOPIC_OF = {"LidarSource": "scan", "AhrsSource": "imu", "GnssSource": "fix", "CameraSource": "rgbd"}


class StampCheck(Component):
    def __init__(self, sim: Any) -> None:
        super().__init__("sim/stamps")
        self.sim = sim
        self.got: dict[str, list[int]] = {}

    def on_start(self) -> None:
        for name, src in self.sim.sources.items():
            stream = TOPIC_OF.get(type(src).__name__)
            if stream is None:
                continue
            self.got[name] = []
            self.subscribe(f"/{name}/{stream}", lambda m, n=name: self.got[n].append(m.stamp_ns))

    def errors_ms(self, name: str) -> np.ndarray:
        if name not in self.sim.sources:
            return np.zeros(0)
        truth = np.asarray(sorted(getattr(self.sim.sources[name], "stamps", [])), np.int64)
        got = np.asarray(self.got.get(name, []), np.int64)
        if len(truth) == 0 or len(got) == 0:
            return np.zeros(0)
        i = np.clip(np.searchsorted(truth, got), 1, len(truth) - 1) if len(truth) > 1 else np.zeros(len(got), int)
        if len(truth) > 1:
            left, right = truth[i - 1], truth[i]
            nearest = np.where(np.abs(got - left) <= np.abs(got - right), left, right)
        else:
            nearest = truth[i]
        return (got - nearest) / 1e6

    def figures(self, name: str) -> dict[str, float]:
        e = self.errors_ms(name)
        if len(e) == 0:
            return {}
        a = np.abs(e)
        return {"stamp_error_mean_ms": round(float(e.mean()), 4),
                "stamp_error_median_ms": round(float(np.median(a)), 4),
                "stamp_error_p95_ms": round(float(np.percentile(a, 95)), 4)}
