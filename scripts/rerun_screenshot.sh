#!/usr/bin/env bash
# docs/demo_rerun.png: a real rerun viewer's screenshot of the demo's run.rrd, made headless.
#
#   scripts/rerun_screenshot.sh [RUN.rrd] [OUT.png] [AT_S]
#       defaults: runs/demo/run.rrd, docs/demo_rerun.png, 30 (the time cursor, s of stack_time)
#
# The viewer runs with --headless (rerun >= 0.46 renders offscreen, no X server) on Mesa's
# lavapipe Vulkan driver: `apt-get install mesa-vulkan-drivers` once. A doc artifact, not part
# of `make test`. Under Xvfb the windowed viewer stays black here (the GL backend refuses to
# start: "Adapter does not support drawing to texture format R32Float"; on Vulkan the window
# is never presented, and --screenshot-to waits for ever), hence headless.
set -euo pipefail
cd "$(dirname "$0")/.."
RRD=${1:-runs/demo/run.rrd}
OUT=${2:-docs/demo_rerun.png}
AT=${3:-30}
PY=${PYTHON:-.venv/bin/python}
[ -f "$RRD" ] || { echo "no $RRD: run \`make demo\` (or agrihil demo --out DIR) first" >&2; exit 2; }
export WGPU_BACKEND=vulkan
export XDG_RUNTIME_DIR=${XDG_RUNTIME_DIR:-$(mktemp -d)}
"$PY" - "$RRD" "$OUT" "$AT" <<'EOF'
import shutil
import sys
import time
from pathlib import Path

import rerun as rr
from PIL import Image

rrd, out = Path(sys.argv[1]).resolve(), Path(sys.argv[2]).resolve()
exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
viewer = rr.Viewer.spawn(headless=True, port=9877, hide_welcome_screen=True, executable_path=exe,
                         extra_args=["--bind", "127.0.0.1", "--window-size", "1600x900"])
try:
    viewer.open(str(rrd))
    time.sleep(20)  # open() returns before every chunk is in
    viewer.set_time("stack_time", duration=float(sys.argv[3]), play_state="paused")
    time.sleep(2)
    for attempt in range(6):  # lavapipe may paint a frame in more than the client's 15 s
        try:
            viewer.save_screenshot(str(out))
            break
        except TimeoutError:
            print(f"screenshot: no frame within 15 s (attempt {attempt + 1})", file=sys.stderr)
    else:
        sys.exit("screenshot: the viewer painted no frame")
finally:
    viewer.quit()
# a palette PNG: the viewer's flat dark theme keeps its look in 256 colours, at a fifth the size
Image.open(out).convert("RGB").quantize(256).save(out, optimize=True)
print(f"wrote {out} ({out.stat().st_size // 1024} kB)")
EOF
