#!/usr/bin/env python3
"""Record reference traces from Gymnasium's own CartPole-v1 and Pendulum-v1.

The Rust envs `cartpole-fl-ood` and `pendulum-params` claim Gymnasium's dynamics, observations,
rewards and flags; `csp-host/tests/gym_parity.rs` replays the traces written here and compares
every step. Run it from the repository root after `bash tools/setup-python.sh`:

    .cache/venv/bin/python tools/record_traces.py --out csp-host/tests/fixtures/gym

What the recorder does per trace, mirroring what the Rust env does around the same physics:

* It builds `gymnasium.make(ID).unwrapped` wrapped in Gymnasium's own `TimeLimit(200)` (so
  `truncated` is Gymnasium's), sets the task parameters on the env object and resets it (which
  clears CartPole's `steps_beyond_terminated` and the time limit's counter), then overwrites
  `env.state` with the trace's initial state (float64).
* CartPole (`force_mag`, `length`): `polemass_length = masspole * length` and
  `total_mass = masspole + masscart` are recomputed. An action `a` (float32, clipped to [-1, 1]
  as rlkit's NormalizedBoxEnv does) is applied by setting `env.force_mag = F * a` in Python
  floats and stepping with the discrete action 1, so the force is `F * a` exactly as the Rust env
  computes `force_mag * action` in f64.
* Pendulum (`g`, `m`, `l`): the action box is [-2, 2], so `a` (clipped) becomes the torque
  `u = 2 a`, passed as a float64 array. (A float32 array would make NumPy 2 evaluate the torque
  terms in float32 under NEP 50; the Rust env and this reference stay in float64.)

Actions are float32-representable numbers; JSON floats are written with Python's repr, which
round-trips. The output is deterministic: every random choice comes from fixed seeds.
"""

from __future__ import annotations

import argparse
import math
import platform
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
from gymnasium.wrappers import TimeLimit

from trace_common import f32, write_all

MAX_STEPS = 200


def clip_unit(a: float) -> float:
    """Clip a float32 action to [-1, 1] (exact in float32)."""
    return float(np.clip(np.float32(a), np.float32(-1.0), np.float32(1.0)))


class CartPole:
    env_id = "cartpole-fl-ood"
    gym_id = "CartPole-v1"

    def __init__(self, task: dict[str, float], state: list[float]):
        self.env = TimeLimit(gym.make(self.gym_id).unwrapped, max_episode_steps=MAX_STEPS)
        base = self.env.unwrapped
        self.force = float(task["force_mag"])
        base.length = float(task["length"])
        base.polemass_length = base.masspole * base.length
        base.total_mass = base.masspole + base.masscart
        self.env.reset(seed=0)
        base.state = np.array(state, dtype=np.float64)
        self.base = base

    def initial_obs(self) -> list[float]:
        return np.array(self.base.state, dtype=np.float32).tolist()

    def step(self, action: list[float]):
        self.base.force_mag = self.force * clip_unit(action[0])
        return self.env.step(1)


class Pendulum:
    env_id = "pendulum-params"
    gym_id = "Pendulum-v1"

    def __init__(self, task: dict[str, float], state: list[float]):
        self.env = TimeLimit(gym.make(self.gym_id).unwrapped, max_episode_steps=MAX_STEPS)
        base = self.env.unwrapped
        base.g = float(task["g"])
        base.m = float(task["m"])
        base.l = float(task["l"])
        self.env.reset(seed=0)
        base.state = np.array(state, dtype=np.float64)
        self.base = base

    def initial_obs(self) -> list[float]:
        return self.base._get_obs().tolist()

    def step(self, action: list[float]):
        u = 2.0 * clip_unit(action[0])
        return self.env.step(np.array([u], dtype=np.float64))


def record(kind, name: str, task: dict, state: list[float], policy, max_steps: int,
           extra_after_done: int) -> dict:
    """Step `policy(obs, t)` until the episode ends (terminated or truncated) plus
    `extra_after_done` steps, or `max_steps` steps in all."""
    sim = kind(task, state)
    obs = sim.initial_obs()
    trace = {
        "env": kind.env_id,
        "gym_id": kind.gym_id,
        "name": name,
        "recorded_with": {
            "gymnasium": gym.__version__,
            "numpy": np.__version__,
            "python": platform.python_version(),
        },
        "task": task,
        "state": state,
        "initial_obs": obs,
        "actions": [],
        "steps": [],
    }
    done_at = None
    for t in range(max_steps):
        action = [f32(a) for a in policy(obs, t)]
        obs_arr, reward, terminated, truncated, _ = sim.step(action)
        obs = obs_arr.tolist()
        trace["actions"].append(action)
        trace["steps"].append({
            "obs": obs,
            "reward": float(reward),
            "terminated": bool(terminated),
            "truncated": bool(truncated),
        })
        if done_at is None and (terminated or truncated):
            done_at = t
        if done_at is not None and t - done_at >= extra_after_done:
            break
    return trace


def random_policy(seed: int, low: float = -1.0, high: float = 1.0):
    rng = np.random.default_rng(seed)
    return lambda obs, t: [rng.uniform(low, high)]


def cartpole_pd(force: float, noise: float, seed: int):
    """A hand-tuned balancing controller (roughly an LQR gain) with uniform action noise."""
    rng = np.random.default_rng(seed)

    def act(obs, t):
        x, xd, th, thd = obs
        u = (1.0 * x + 1.6 * xd + 18.0 * th + 3.0 * thd) / force
        return [u + rng.uniform(-noise, noise)]
    return act


def bang_bang(index: int, scale: float = 1.0):
    """Full action in the direction of obs[index] (0 when it is exactly 0)."""
    return lambda obs, t: [scale * float(np.sign(obs[index]))]


def traces() -> list[dict]:
    rng = np.random.default_rng(20240611)
    unif = lambda lo, hi: float(rng.uniform(lo, hi))  # noqa: E731
    small_state = lambda: [unif(-0.05, 0.05) for _ in range(4)]  # noqa: E731
    out = []
    # CartPole: random actions into termination, then steps past it (reward 0 there).
    out.append(record(CartPole, "cartpole_default_random",
                      {"force_mag": 10.0, "length": 0.5}, small_state(),
                      random_policy(1), MAX_STEPS, extra_after_done=3))
    # A balanced episode on a train-range task that reaches the time limit, and 2 steps beyond.
    task = {"force_mag": unif(5, 15), "length": unif(0.25, 0.75)}
    out.append(record(CartPole, "cartpole_train_balanced", task, small_state(),
                      cartpole_pd(task["force_mag"], 0.3, 2), MAX_STEPS + 2,
                      extra_after_done=2))
    # Out of distribution: short pole, strong force, a noisy high-gain controller whose actions
    # often lie beyond [-1, 1] (clipped).
    task = {"force_mag": unif(15, 20), "length": unif(0.05, 0.25)}
    out.append(record(CartPole, "cartpole_ood_short_strong", task, small_state(),
                      cartpole_pd(task["force_mag"] / 3.0, 1.5, 3), MAX_STEPS,
                      extra_after_done=2))
    # Out of distribution: long pole, weak force, bang-bang on theta_dot from a tilted start.
    out.append(record(CartPole, "cartpole_ood_long_weak",
                      {"force_mag": unif(1, 5), "length": unif(0.75, 1.0)},
                      [0.5, -0.2, 0.15, 0.1], bang_bang(3), MAX_STEPS, extra_after_done=2))
    # Pendulum: default physics, random actions, 2 steps past the time limit.
    out.append(record(Pendulum, "pendulum_default_random",
                      {"g": 10.0, "m": 1.0, "l": 1.0}, [unif(-math.pi, math.pi), unif(-1, 1)],
                      random_policy(4), MAX_STEPS + 2, extra_after_done=2))
    # Light, short pendulum pumped with bang-bang torque (beyond the box): speed hits the clip.
    out.append(record(Pendulum, "pendulum_light_spin",
                      {"g": unif(5, 15), "m": unif(0.5, 0.7), "l": unif(0.5, 0.7)}, [3.0, 0.0],
                      bang_bang(2, 1.7), MAX_STEPS, extra_after_done=0))
    # Heavy, long pendulum from wrapped angles (angle_normalize), random actions beyond the box.
    out.append(record(Pendulum, "pendulum_heavy_wrapped",
                      {"g": unif(5, 15), "m": unif(1.3, 1.5), "l": unif(1.3, 1.5)},
                      [7.5, -0.8], random_policy(5, -1.3, 1.3), MAX_STEPS, extra_after_done=0))
    # Sampled parameters, a far negative angle, and tiny actions.
    out.append(record(Pendulum, "pendulum_sampled_tiny_actions",
                      {"g": unif(5, 15), "m": unif(0.5, 1.5), "l": unif(0.5, 1.5)},
                      [-20.0, 3.0], random_policy(6, -1e-6, 1e-6), MAX_STEPS, extra_after_done=0))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="folder for the <name>.json traces")
    args = ap.parse_args()
    # Two traces step past termination on purpose (Gymnasium pays 0 there); silence its warning.
    warnings.filterwarnings("ignore", message=".*already returned terminated = True.*")
    write_all(traces(), args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
