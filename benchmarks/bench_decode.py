"""`agrihil decode` on garbage against the same command on a valid capture of the same size.

A field engineer who points `decode` at the wrong file (or the wrong format) should get a
summary in about the time a good file takes, not minutes of skipping. Each run is the real
command in a subprocess (start-up included, as a user sees it), stdout discarded:

- ``garbage``: N MB of seeded random bytes;
- ``valid``: a real capture from ``../shared/realdata`` repeated to the same size (gpsd's
  u-blox log for nmea/ubx, the URG-04LX GD reply for scip, the MTi frames for xbus);
  without realdata only the garbage figures are printed.

``--pythonpath DIR`` runs another tree's agrihil (e.g. the main checkout) for a before/after.

Run: ``python benchmarks/bench_decode.py [--mb 50] [--kinds nmea,ubx] [--pythonpath DIR]
[--garbage-only] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agrihil.figures import Figures  # noqa: E402

REALDATA = ROOT.parent / "shared" / "realdata"


def _valid_sample(kind: str) -> bytes | None:
    if kind in ("nmea", "ubx"):
        p = REALDATA / "gpsd" / "ublox-zed-f9r.log"
        return p.read_bytes() if p.exists() else None
    if kind == "scip":
        p = REALDATA / "hokuyo_scip2" / "urg04lx_ug01_GD0044072501.raw"
        return p.read_bytes() if p.exists() else None
    p = REALDATA / "xsens_mti" / "xbus_frames_from_tests.json"
    if not p.exists():
        return None
    return b"".join(bytes.fromhex(f["frame_hex"]) for f in json.loads(p.read_text())["frames"])


def _run(kind: str, path: Path, pythonpath: str) -> float:
    env = {**os.environ, "PYTHONPATH": pythonpath}
    t0 = time.perf_counter()
    # cwd too: `python -m` puts the current directory ahead of PYTHONPATH
    subprocess.run([sys.executable, "-m", "agrihil", "decode", kind, str(path)], env=env,
                   cwd=pythonpath, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                   check=False)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mb", type=float, default=10.0)
    ap.add_argument("--kinds", default="nmea,ubx,scip,xbus")
    ap.add_argument("--pythonpath", default=str(ROOT))
    ap.add_argument("--garbage-only", action="store_true", help="skip the valid captures")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    size = int(a.mb * 1e6)
    fig = Figures("bench_decode", inputs={"mb": a.mb, "agrihil": a.pythonpath})
    with tempfile.TemporaryDirectory() as tmp:
        garbage = Path(tmp) / "garbage.bin"
        garbage.write_bytes(random.Random(1).randbytes(size))
        for kind in a.kinds.split(","):
            fig.add("garbage_s", round(_run(kind, garbage, a.pythonpath), 2), method=kind)
            sample = None if a.garbage_only else _valid_sample(kind)
            if sample:
                valid = Path(tmp) / f"valid.{kind}"
                valid.write_bytes((sample * (size // len(sample) + 1))[:size])
                fig.add("valid_s", round(_run(kind, valid, a.pythonpath), 2), method=kind)
    fig.print(a.json)


if __name__ == "__main__":
    main()
