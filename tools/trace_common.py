"""What the Gymnasium trace recorders share: float32 rounding and the fixture file layout.

Imported by tools/record_traces.py, tools/record_box2d_traces.py and tools/record_mujoco_traces.py
(Python puts the script's own folder on the import path, so run them as `python tools/NAME.py`).
"""

from __future__ import annotations

import json

import numpy as np


def f32(x: float) -> float:
    """The float32 value nearest to x, as a Python float."""
    return float(np.float32(x))


def dump(trace: dict) -> str:
    """JSON text with one step per line (small diffs, readable), floats in repr precision."""
    head = {k: v for k, v in trace.items() if k not in ("actions", "steps")}
    lines = ["{"]
    for k, v in head.items():
        lines.append(f"{json.dumps(k)}: {json.dumps(v)},")
    lines.append(f'"actions": {json.dumps(trace["actions"])},')
    lines.append('"steps": [')
    lines.append(",\n".join(json.dumps(s) for s in trace["steps"]))
    lines.append("]")
    lines.append("}")
    return "\n".join(lines) + "\n"
