"""A topic of a log as CSV, for the engineer who wants a spreadsheet.

Every ROS message is flattened: nested fields become dotted columns (``header.stamp.sec``),
arrays of up to 16 numbers become one column each (``position_covariance.0``), longer arrays
one space-separated cell, ``uint8[]`` data one hex cell. URL passwords in strings are masked. The first columns are the log time
and, where there is a header, the stamp in seconds.
"""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from agrihil.config import redact_secrets
from agrihil.logging import bagio, rosmsgs

SPREAD_MAX = 16


def flatten(msg: Any, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    if not dataclasses.is_dataclass(msg):
        out[prefix or "value"] = msg
        return out
    for f in dataclasses.fields(msg):  # ClassVar constants (STATUS_FIX ...) are not fields
        name = f.name
        if name.startswith("__"):  # rosbags' __msgtype__ marker
            continue
        v = getattr(msg, name)
        key = f"{prefix}{name}"
        if hasattr(v, "__dataclass_fields__"):
            out.update(flatten(v, key + "."))
        elif isinstance(v, np.ndarray):
            if v.dtype == np.uint8 and v.ndim == 1 and len(v) > SPREAD_MAX:
                out[key] = v.tobytes().hex()
            elif v.size <= SPREAD_MAX:
                for i, x in enumerate(v.reshape(-1)):
                    out[f"{key}.{i}"] = x.item()
            else:
                out[key] = " ".join(repr(x.item()) for x in v.reshape(-1))
        elif isinstance(v, list):
            if v and hasattr(v[0], "__dataclass_fields__"):
                for i, item in enumerate(v):
                    out.update(flatten(item, f"{key}.{i}."))
            else:
                out[key] = " ".join(str(x) for x in v)
        else:
            # a log written before passwords were masked still never puts one in a CSV
            out[key] = redact_secrets(v) if isinstance(v, str) else v
    return out


def export_csv(log: str | Path, topic: str, path: str | Path) -> int:
    rows = []
    for m in bagio.iter_messages(log, [topic]):
        row: dict[str, Any] = {"log_time_s": m.log_ns / 1e9}
        if hasattr(m.msg, "header"):
            row["stamp_s"] = rosmsgs.stamp_of(m.msg.header) / 1e9
        row.update(flatten(m.msg))
        rows.append(row)
    cols: dict[str, None] = {}
    for r in rows:  # union of columns, first-seen order (variable-length lists differ)
        cols.update(dict.fromkeys(r))
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(cols), restval="")
        w.writeheader()
        w.writerows(rows)
    return len(rows)
