#!/usr/bin/env python3
"""Record reference traces from Gymnasium's own LunarLanderContinuous-v3 (Box2D).

The Rust env `lunarlander-g` claims Gymnasium's physics, observations, rewards and flags;
`csp-host/tests/box2d_parity.rs` replays the traces written here through it. Run from the
repository root after `bash tools/setup-python.sh`:

    .cache/venv/bin/python tools/record_box2d_traces.py --out csp-host/tests/fixtures/box2d

How a trace is recorded:

* The env is `gym.make("LunarLander-v3", continuous=True, gravity=g)`: Gymnasium's own wrappers,
  including `TimeLimit(1000)`, so `truncated` is Gymnasium's. No render mode, so no particles.
* Before the reset, the env's random generator is replaced by a proxy around
  `gymnasium.utils.seeding.np_random(seed)` (the generator `reset(seed=seed)` would build) that
  logs every `uniform` draw; the env is then reset without a seed, so it keeps the proxy. The log
  gives, in Gymnasium's order, the 12 raw terrain heights, the initial force (fx, fy) and two
  dispersion draws per step, the first pair belonging to the step that `reset` itself runs.
  The proxy refuses any other kind of draw, so a change in Gymnasium's use of its RNG fails loudly.
* Each trace stores the Rust env's `reset_to_state` object (`terrain`, `initial_force`, the whole
  `dispersion` list), the observation `reset` returned, and per step the action (float32 values),
  the observation, the reward, `terminated` and `truncated`. It stops at the first step that is
  terminated or truncated.

Observations are float32; they are written as the shortest decimal that reads back (through
float64) as the same float32, and the recorder checks that. Rewards and draws are float64, written
with Python's repr, which round-trips. Every random choice comes from fixed seeds.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
from pathlib import Path

import Box2D
import gymnasium as gym
import numpy as np
from gymnasium.envs.box2d import lunar_lander
from gymnasium.utils import seeding

from trace_common import f32


class LoggingGenerator:
    """Forwards `uniform` to a NumPy generator and logs each draw."""

    def __init__(self, inner: np.random.Generator):
        self.inner = inner
        self.log: list[tuple[float, float, list[float]]] = []

    def uniform(self, low=0.0, high=1.0, size=None):
        out = self.inner.uniform(low, high, size)
        values = np.atleast_1d(np.asarray(out, dtype=np.float64)).tolist()
        self.log.append((float(low), float(high), values))
        return out

    def __getattr__(self, name):
        raise AttributeError(f"the recorder only expects uniform draws, got `{name}`")


def f32_text(x: float) -> float | str:
    """The shortest decimal of float32 x that reads back through float64 as x (as a JSON number)."""
    v = np.float32(x)
    s = np.format_float_positional(v, unique=True, trim="-")
    if np.float32(float(s)) != v:
        s = repr(float(v))
    assert np.float32(float(s)) == v
    return json.loads(s) if "." in s or "e" in s else int(s)


class Policy:
    def __init__(self, kind: str, rng: np.random.Generator):
        self.kind = kind
        self.rng = rng

    def __call__(self, env, obs) -> np.ndarray:
        if self.kind == "random":
            # Three decimals keep the fixture small; values are float32 either way.
            a = np.round(self.rng.uniform(-1.0, 1.0, size=2), 3)
        elif self.kind == "engines_off":
            a = np.array([-1.0, 0.0])
        elif self.kind == "heuristic":
            a = lunar_lander.heuristic(env, obs)
        elif self.kind == "hover":
            # Gymnasium's heuristic with a fixed height target: it never lands, so the episode
            # runs to the time limit.
            s = obs
            angle_targ = np.clip(s[0] * 0.5 + s[2] * 1.0, -0.4, 0.4)
            angle_todo = (angle_targ - s[4]) * 0.5 - s[5] * 1.0
            hover_todo = (0.8 - s[1]) * 0.5 - s[3] * 0.5
            a = np.clip([hover_todo * 20 - 1, -angle_todo * 20], -1, 1)
        else:
            raise ValueError(self.kind)
        return np.asarray(a, dtype=np.float32)


def record(name: str, gravity: float, seed: int, policy: str, max_steps: int) -> dict:
    env = gym.make("LunarLander-v3", continuous=True, gravity=gravity)
    base = env.unwrapped
    gen = LoggingGenerator(seeding.np_random(seed)[0])
    base._np_random = gen
    obs, _ = env.reset()
    assert base._np_random is gen, "reset replaced the logging generator"
    initial_obs = [f32_text(v) for v in obs]
    pol = Policy(policy, np.random.default_rng(1000 + seed))
    steps = []
    for _ in range(max_steps):
        a = pol(env, obs)
        obs, reward, terminated, truncated, _ = env.step(a)
        steps.append(
            {
                "action": [f32_text(v) for v in a],
                "obs": [f32_text(v) for v in obs],
                "reward": float(reward),
                "terminated": bool(terminated),
                "truncated": bool(truncated),
            }
        )
        if terminated or truncated:
            break
    env.close()

    log = gen.log
    h = lunar_lander.VIEWPORT_H / lunar_lander.SCALE
    (lo, hi, terrain), rest = log[0], log[1:]
    assert (lo, hi, len(terrain)) == (0.0, h / 2, 12), log[0]
    force = [rest[0][2][0], rest[1][2][0]]
    assert all(r[:2] == (-1000.0, 1000.0) for r in rest[:2]), rest[:2]
    draws = rest[2:]
    assert all(r[:2] == (-1.0, 1.0) and len(r[2]) == 1 for r in draws)
    assert len(draws) == 2 * (len(steps) + 1), (len(draws), len(steps))
    u = [r[2][0] for r in draws]
    dispersion = [[u[2 * i], u[2 * i + 1]] for i in range(len(u) // 2)]
    return {
        "name": name,
        "gym_id": "LunarLanderContinuous-v3",
        "policy": policy,
        "seed": seed,
        "task": {"gravity": gravity},
        "state": {"terrain": terrain, "initial_force": force, "dispersion": dispersion},
        "initial_obs": initial_obs,
        "steps": steps,
    }


TRACES = [
    # name, gravity, seed, policy, max steps
    ("random_g10", -10.0, 1, "random", 1000),
    ("random_g4_5", -4.5, 2, "random", 1000),
    ("random_g11_5", -11.5, 3, "random", 1000),
    ("engines_off", -10.0, 4, "engines_off", 1000),
    ("heuristic_g10", -10.0, 5, "heuristic", 1000),
    ("heuristic_g6", -6.0, 6, "heuristic", 1000),
    ("hover_g8", -8.0, 7, "hover", 600),
]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("csp-host/tests/fixtures/box2d"))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    meta = {
        "python": platform.python_version(),
        "gymnasium": gym.__version__,
        "numpy": np.__version__,
        "box2d": Box2D.__version__,
    }
    for name, gravity, seed, policy, max_steps in TRACES:
        trace = record(name, gravity, seed, policy, max_steps)
        trace["recorded_with"] = meta
        last = trace["steps"][-1]
        path = args.out / f"{name}.json"
        path.write_text(json.dumps(trace, separators=(",", ":")) + "\n")
        print(
            f"{path}: {len(trace['steps'])} steps, last reward {last['reward']:.3f}, "
            f"terminated {last['terminated']}, truncated {last['truncated']}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
