#!/usr/bin/env python3
"""Record reference traces from Gymnasium's own MuJoCo v5 envs (InvertedDoublePendulum-v5,
Hopper-v5, Walker2d-v5, HalfCheetah-v5) with the PyPI `mujoco==3.17.0` package.

The Rust envs `inverted-double-pendulum-params`, `hopper-params`, `walker2d-params` and
`cheetah-vel-ood` (cargo feature `mujoco`) claim Gymnasium's physics, observations, rewards and
flags; `csp-host/tests/mujoco_parity.rs` replays the traces written here and compares every step.
Run it from the repository root after `bash tools/setup-python.sh`:

    .cache/venv/bin/python tools/record_mujoco_traces.py --out csp-host/tests/fixtures/mujoco

What the recorder does per trace, mirroring what the Rust env does:

* It builds `gymnasium.make(GYM_ID, max_episode_steps=200)` with the v5 default options (for
  HalfCheetah, `ctrl_cost_weight=0.05`, so Gymnasium's own `info["reward_ctrl"]` is the
  `-0.05 sum a^2` term of cheetah-vel-ood).
* Task (the `*-params` envs): one exponent k per element of the model file's `body_mass`,
  `body_inertia`, `dof_damping` and `geom_friction` (world body left out), named
  `body_mass.BODY`, `body_inertia.BODY.{x,y,z}`, `dof_damping.JOINT`,
  `geom_friction.GEOM.{slide,spin,roll}` after the loaded model's names; the element of
  `env.unwrapped.model` is set to `file value * 1.5 ** k` (`1.3 ** k` for damping), as
  rand_param_envs' RandomEnv does. For cheetah-vel-ood the task is the goal velocity, which only
  changes the reward: `-abs(info["x_velocity"] - goal) + info["reward_ctrl"]`.
* Initial state: `env.reset(seed=...)` (Gymnasium's own reset noise), then the qpos/qvel it
  produced are written to the trace and set again with `set_state` (which runs `mj_forward`), the
  same call the Rust env's `reset_to_state` mirrors.
* Actions: float32 numbers, some beyond [-1, 1]; Gymnasium gets them clipped to [-1, 1] as
  float32 arrays (rlkit's NormalizedBoxEnv clips; every ctrlrange is [-1, 1]), the trace keeps
  the unclipped ones (the Rust env clips).
* Observations are written as Gymnasium's float64 values, rewards as float64, both in repr
  precision (round-trips exactly). The output is deterministic: every random choice comes from
  fixed seeds.
"""

from __future__ import annotations

import argparse
import platform
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np

from trace_common import f32, write_all

MAX_STEPS = 200


def param_names(model) -> list[str]:
    """The task parameters of a `*-params` env, in the Rust tables' order."""
    names = []
    bodies = [model.body(i).name for i in range(1, model.nbody)]
    names += [f"body_mass.{b}" for b in bodies]
    names += [f"body_inertia.{b}.{c}" for b in bodies for c in "xyz"]
    assert model.njnt == model.nv, "one dof per joint"
    names += [f"dof_damping.{model.joint(j).name}" for j in range(model.njnt)]
    names += [f"geom_friction.{model.geom(g).name}.{c}" for g in range(model.ngeom)
              for c in ("slide", "spin", "roll")]
    return names


def apply_task(model, task: dict[str, float]) -> None:
    """Multiply the model file's elements (the model is fresh from gym.make) by the task's
    1.5 ** k (1.3 ** k for damping)."""
    base = {f: getattr(model, f).copy()
            for f in ("body_mass", "body_inertia", "dof_damping", "geom_friction")}
    for name, k in task.items():
        field, rest = name.split(".", 1)
        if field == "body_mass":
            i = model.body(rest).id
            model.body_mass[i] = base[field][i] * 1.5 ** k
        elif field == "body_inertia":
            obj, c = rest.rsplit(".", 1)
            i, j = model.body(obj).id, "xyz".index(c)
            model.body_inertia[i, j] = base[field][i, j] * 1.5 ** k
        elif field == "dof_damping":
            d = model.jnt_dofadr[model.joint(rest).id]
            model.dof_damping[d] = base[field][d] * 1.3 ** k
        elif field == "geom_friction":
            obj, c = rest.rsplit(".", 1)
            i, j = model.geom(obj).id, ("slide", "spin", "roll").index(c)
            model.geom_friction[i, j] = base[field][i, j] * 1.5 ** k
        else:
            raise ValueError(name)


class Sim:
    """One Gymnasium v5 env at one task, started from the state of `reset(seed=reset_seed)`."""

    def __init__(self, env_id: str, gym_id: str, task: dict[str, float], reset_seed: int):
        self.env_id = env_id
        self.gym_id = gym_id
        kwargs = {"ctrl_cost_weight": 0.05} if env_id == "cheetah-vel-ood" else {}
        self.env = gym.make(gym_id, max_episode_steps=MAX_STEPS, **kwargs)
        base = self.env.unwrapped
        self.goal = None
        if env_id == "cheetah-vel-ood":
            self.goal = float(task["goal_velocity"])
        else:
            assert sorted(task) == sorted(param_names(base.model))
            apply_task(base.model, task)
        self.env.reset(seed=reset_seed)
        self.state = {"qpos": base.data.qpos.tolist(), "qvel": base.data.qvel.tolist()}
        base.set_state(np.array(self.state["qpos"]), np.array(self.state["qvel"]))
        self.base = base

    def initial_obs(self) -> list[float]:
        return self.base._get_obs().tolist()

    def step(self, action: list[float]):
        a = np.clip(np.array(action, dtype=np.float32), np.float32(-1.0), np.float32(1.0))
        obs, reward, terminated, truncated, info = self.env.step(a)
        if self.goal is not None:
            reward = -abs(info["x_velocity"] - self.goal) + info["reward_ctrl"]
        return obs, float(reward), bool(terminated), bool(truncated)


def record(env_id: str, gym_id: str, name: str, task: dict, reset_seed: int, policy,
           max_steps: int, extra_after_done: int) -> dict:
    """Step `policy(obs, t)` until the episode ends (terminated or truncated) plus `extra_after_done`
    steps, or `max_steps` steps in all."""
    sim = Sim(env_id, gym_id, task, reset_seed)
    trace = {
        "env": env_id,
        "gym_id": gym_id,
        "name": name,
        "recorded_with": {
            "gymnasium": gym.__version__,
            "mujoco": mujoco.__version__,
            "numpy": np.__version__,
            "python": platform.python_version(),
        },
        "task": task,
        "state": sim.state,
        "initial_obs": sim.initial_obs(),
        "actions": [],
        "steps": [],
    }
    done_at = None
    obs = np.array(trace["initial_obs"])
    for t in range(max_steps):
        action = [f32(a) for a in policy(obs, t)]
        obs, reward, terminated, truncated = sim.step(action)
        trace["actions"].append(action)
        trace["steps"].append({
            "obs": obs.tolist(),
            "reward": reward,
            "terminated": terminated,
            "truncated": truncated,
        })
        if done_at is None and (terminated or truncated):
            done_at = t
        if done_at is not None and t - done_at >= extra_after_done:
            break
    return trace


def random_policy(seed: int, dim: int, low: float, high: float):
    rng = np.random.default_rng(seed)
    return lambda obs, t: rng.uniform(low, high, dim).tolist()


def sinus_policy(dim: int, amp: float, period: float):
    """A smooth gait-like pattern (phase-shifted sines), for long locomotion episodes."""
    return lambda obs, t: [amp * float(np.sin(2 * np.pi * t / period + j)) for j in range(dim)]


def pendulum_balance(noise: float, seed: int):
    """A linear balancing controller for InvertedDoublePendulum (gains found by random search on
    the model file's model; it keeps the poles up for about 85 steps) plus uniform noise."""
    rng = np.random.default_rng(seed)
    w = np.array([0.345, 4.161, -0.982, -1.003, -2.853, -2.350])

    def act(obs, t):
        return [float(np.dot(w, obs[[0, 1, 2, 5, 6, 7]])) + rng.uniform(-noise, noise)]
    return act


def sampled_task(rng, names: list[str]) -> dict[str, float]:
    return {n: float(rng.uniform(-3.0, 3.0)) for n in names}


def traces() -> list[dict]:
    rng = np.random.default_rng(20261214)
    out = []
    envs = [
        ("inverted-double-pendulum-params", "InvertedDoublePendulum-v5", 1),
        ("hopper-params", "Hopper-v5", 3),
        ("walker2d-params", "Walker2d-v5", 6),
    ]
    for env_id, gym_id, dim in envs:
        names = param_names(gym.make(gym_id).unwrapped.model)
        short = env_id.split("-params")[0].replace("-", "_")
        default = {n: 0.0 for n in names}
        # The model file's model, random actions (some beyond the box), 2 steps past the end.
        out.append(record(env_id, gym_id, f"{short}_default_random", default, 1,
                          random_policy(2, dim, -1.2, 1.2), MAX_STEPS, extra_after_done=2))
        # Two sampled tasks: small random actions, and a smooth periodic pattern.
        out.append(record(env_id, gym_id, f"{short}_task_a_small", sampled_task(rng, names), 3,
                          random_policy(4, dim, -0.3, 0.3), MAX_STEPS, extra_after_done=0))
        out.append(record(env_id, gym_id, f"{short}_task_b_sinus", sampled_task(rng, names), 5,
                          sinus_policy(dim, 0.8, 25.0), MAX_STEPS, extra_after_done=0))
    # Balanced double pendulums: the model file's model and a sampled task.
    idp = ("inverted-double-pendulum-params", "InvertedDoublePendulum-v5")
    names = param_names(gym.make(idp[1]).unwrapped.model)
    out.append(record(*idp, "inverted_double_pendulum_default_balance",
                      {n: 0.0 for n in names}, 9, pendulum_balance(0.05, 10), MAX_STEPS,
                      extra_after_done=0))
    out.append(record(*idp, "inverted_double_pendulum_task_c_balance",
                      sampled_task(rng, names), 11, pendulum_balance(0.05, 12), MAX_STEPS,
                      extra_after_done=0))
    cheetah = ("cheetah-vel-ood", "HalfCheetah-v5")
    out.append(record(*cheetah, "cheetah_train_goal_random",
                      {"goal_velocity": float(rng.uniform(0.0, 2.5))}, 6,
                      random_policy(7, 6, -1.2, 1.2), MAX_STEPS, extra_after_done=0))
    out.append(record(*cheetah, "cheetah_ood_goal_sinus",
                      {"goal_velocity": float(rng.uniform(2.5, 3.0))}, 8,
                      sinus_policy(6, 1.0, 10.0), 120, extra_after_done=0))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="folder for the <name>.json traces")
    args = ap.parse_args()
    # Some traces step past termination on purpose; silence Gymnasium's warnings about that.
    warnings.filterwarnings("ignore", message=".*already returned terminated = True.*")
    write_all(traces(), args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
