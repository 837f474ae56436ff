"""What the Gymnasium trace recorders share: float32 rounding and the fixture file layout.

Imported by tools/record_traces.py, tools/record_box2d_traces.py and tools/record_mujoco_traces.py
(Python puts the script's own folder on the import path, so run them as `python tools/NAME.py`).
"""

from __future__ import annotations

import json
from pathlib import Path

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


def write_all(traces: list[dict], out: Path) -> None:
    """Writes each trace to `out/<name>.json` (after checking its actions are float32) and prints
    one line per trace: steps, return and how it ended."""
    out.mkdir(parents=True, exist_ok=True)
    for trace in traces:
        for a in trace["actions"]:
            assert all(f32(v) == v for v in a), "actions must be float32-representable"
        path = out / f"{trace['name']}.json"
        path.write_text(dump(trace))
        last = trace["steps"][-1]
        ret = sum(s["reward"] for s in trace["steps"])
        print(f"{path}: {len(trace['steps'])} steps, return {ret:.3f}, "
              f"terminated {last['terminated']}, truncated {last['truncated']}")
