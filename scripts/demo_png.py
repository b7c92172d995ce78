"""docs/demo.png from a demo recording (matplotlib): the truth rows, the detected rows placed at
the true pose, the vehicle path. The rerun viewer's own picture: scripts/rerun_screenshot.sh.

    PYTHONPATH=. python scripts/demo_png.py runs/demo/run.mcap docs/demo.png
"""
import sys
from pathlib import Path
import numpy as np
import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt
from agrihil.logging import bagio, rosmsgs
from agrihil.fusion.buffers import PoseBuffer

rec = Path(sys.argv[1]); out = Path(sys.argv[2])
topics = ["/truth/row_lines", "/truth/pose", "/fusion/pose", "/rows/gridmap"]
truth_xy, fused_xy, lines, ests = [], [], {}, []
poses = PoseBuffer(max_age_s=1e9, max_extrapolate_s=0.2)
for m in bagio.iter_messages(rec, topics):
    msg = rosmsgs.decode(m.msgtype, m.msg, m.log_ns)
    if m.topic == "/truth/row_lines":
        pts = np.asarray(msg.points, float)
        for lab in np.unique(msg.labels):
            lines[int(lab)] = pts[np.asarray(msg.labels) == lab, :2]
    elif m.topic == "/truth/pose":
        truth_xy.append(msg.position[:2]); poses.add_estimate(msg)
    elif m.topic == "/fusion/pose":
        fused_xy.append(msg.position[:2])
    elif m.topic == "/rows/gridmap" and msg.valid:
        ests.append(msg)
fig, ax = plt.subplots(figsize=(12, 3.2), dpi=110)
for k, xy in lines.items():
    ax.plot(xy[:, 0], xy[:, 1], color="0.75", lw=6, solid_capstyle="butt", zorder=1,
            label="crop rows (truth)" if k == min(lines) else None)
first = True
for e in ests[::3]:
    p = poses.pose_at(e.stamp_ns)
    if p is None:
        continue
    c, s = np.cos(p.yaw), np.sin(p.yaw)
    for r in e.rows:
        xs = np.linspace(0.0, 3.0, 2)
        bx = r.point[0] + xs * r.direction[0]; by = r.point[1] + xs * r.direction[1]
        ax.plot(p.x + c * bx - s * by, p.y + s * bx + c * by, color="tab:green", lw=0.8, alpha=0.5,
                zorder=2, label="detected rows (/rows/gridmap, placed at the true pose)" if first else None)
        first = False
t = np.asarray(truth_xy); f = np.asarray(fused_xy)
ax.plot(t[:, 0], t[:, 1], color="black", lw=1.5, zorder=3, label="vehicle path (truth)")
if len(f):
    ax.plot(f[:, 0], f[:, 1], color="tab:red", lw=1.0, ls="--", zorder=4, label="vehicle path (/fusion/pose)")
ax.set_xlim(t[:, 0].min() - 1, t[:, 0].max() + 3)
ax.set_ylim(t[:, 1].mean() - 2.2, t[:, 1].mean() + 2.2)
ax.set_aspect("equal"); ax.set_xlabel("x east (m)"); ax.set_ylabel("y north (m)")
ax.set_title("agrihil demo (strawberry, 60 s): the robot steering itself on its grid-map rows")
ax.legend(loc="upper left", fontsize=8, ncol=2)
fig.tight_layout(); fig.savefig(out)
print("wrote", out, len(ests), "estimates", len(lines), "rows")
