"""Seeded perturbations that leave a task in the odd states a failing policy or a person may.

They test that a scripted expert can take over mid-episode (the simulated human's
corrections, FIRE.md). Each drives the *unwrapped* env for ``steps`` control steps:

- ``random``: piecewise-constant uniform random actions (the gripper, where there is one,
  opens and closes at random; the 6-DoF tool tilts and turns at random);
- ``expert_then_random``: the noisy expert makes progress (often a grasp), then random
  actions take over (often dropping the object somewhere);
- ``lure``: the noisy expert brings the object to a random decoy point instead of the goal
  (the cube pushed to an odd place, the cylinder or block carried off and dropped), then a
  few random steps;
- ``shove``: lunges through the object from where the tool is or past it on a random side,
  with random moves in between (the 6-DoF tool dives low, tilted and turning).
"""

from __future__ import annotations

import numpy as np

PERTURBATIONS = ("random", "expert_then_random", "lure", "shove")
DECOY_MIN_DISTANCE = 0.12  # a lure's decoy is at least this far (xy) from the goal


def _random_actions(env, rng: np.random.Generator, steps: int):
    """Piecewise-constant uniform random actions, each held for 1 to 5 steps."""
    dim = env.action_space.shape[0]
    left = 0
    action = np.zeros(dim, dtype=np.float32)
    for _ in range(steps):
        if left == 0:
            action = rng.uniform(-1.0, 1.0, dim).astype(np.float32)
            left = int(rng.integers(1, 6))
        left -= 1
        yield action


def task_object(env) -> int:
    """The body the task moves (cube, cylinder or block)."""
    for name in ("cube", "cylinder", "block"):
        if hasattr(env, name):
            return getattr(env, name)
    raise AttributeError(f"{env.task.name}: no known object to perturb")


def _goal_xy(env) -> np.ndarray:
    if hasattr(env, "goal"):  # PushingXY: the goal is a cube
        return env.body_pose(env.goal)[0][:2]
    return np.asarray(env._goal[:2])


def _decoy(env, rng: np.random.Generator) -> np.ndarray:
    """A random point inside the tool's reach (shrunk by 5 cm), away from the goal."""
    spec = env.task
    low = np.asarray(spec.position_low[:2]) + 0.05
    high = np.asarray(spec.position_high[:2]) - 0.05
    goal = _goal_xy(env)
    for _ in range(100):
        point = rng.uniform(low, high)
        if np.linalg.norm(point - goal) >= DECOY_MIN_DISTANCE:
            break
    return point


def _shove(env, rng: np.random.Generator, steps: int):
    """Lunges through the object from where the tool is, with random moves in between.

    The gripper opens and closes at random; the 6-DoF tool dives to near the table and
    tilts and turns at random on the way.
    """
    spec = env.task
    n_motion = len(spec.motion_axes)
    dim = spec.action_dim
    left, lunge = 0, False
    for _ in range(steps):
        if left == 0:
            lunge = not lunge
            left = int(rng.integers(3, 7)) if lunge else int(rng.integers(1, 4))
            random_action = rng.uniform(-1.0, 1.0, dim)
            obj = env.body_pose(task_object(env))[0]
            if rng.random() < 0.5:  # through the object from where the tool is
                through = obj[:2] - env.tcp_position[:2]
            else:  # past it on a random side
                through = rng.normal(0.0, 1.0, 2)
            through /= max(float(np.linalg.norm(through)), 1e-6)
            aim = obj[:2] + rng.normal(0.0, 0.02, 2) + 0.05 * through
            spin = rng.uniform(-1.0, 1.0, 3)
            depth = rng.uniform(spec.position_low[2], spec.position_low[2] + 0.05)
        left -= 1
        if not lunge:
            yield random_action.astype(np.float32)
            continue
        tcp = env.tcp_position
        action = np.array(random_action)  # keeps the random gripper command
        v = np.zeros(n_motion)
        v[:2] = 10.0 * (aim - tcp[:2]) / spec.max_linear_speed
        if n_motion == 6:
            v[2] = 10.0 * (depth - tcp[2]) / spec.max_linear_speed
            v[3:] = spin
        linear = min(3, n_motion)
        peak = np.max(np.abs(v[:linear]))
        if peak > 1.0:
            v[:linear] /= peak
        action[:n_motion] = v
        yield np.clip(action, -1.0, 1.0).astype(np.float32)


def perturb(env, mode: str, steps: int, rng: np.random.Generator, seed: int = 0) -> None:
    """Drive ``env`` (unwrapped, so no time limit) for ``steps`` steps with perturbation ``mode``.

    ``rng`` draws the perturbation; ``seed`` seeds the noisy expert the guided ones use.
    """
    from lerobot_fire.experts import ExpertConfig, make_expert

    if mode not in PERTURBATIONS:
        raise ValueError(f"unknown perturbation {mode!r}; use one of {PERTURBATIONS}.")
    raw = env.unwrapped
    if mode == "random":
        for action in _random_actions(raw, rng, steps):
            raw.step(action)
        return
    if mode == "shove":
        for action in _shove(raw, rng, steps):
            raw.step(action)
        return
    expert = make_expert(env, ExpertConfig(noise=1.0), seed)
    if mode == "expert_then_random":
        guided = int(rng.integers(steps // 3, 2 * steps // 3 + 1))
        tail = steps - guided
    elif mode == "lure":
        expert.goal_override = _decoy(raw, rng)
        tail = min(3, steps)
        guided = steps - tail
    else:
        raise AssertionError(mode)
    for _ in range(guided):
        raw.step(expert.act())
    for action in _random_actions(raw, rng, tail):
        raw.step(action)


def finish(env, expert, max_steps: int) -> tuple[bool, int]:
    """Let ``expert`` continue from the current state for at most ``max_steps`` steps.

    Steps the unwrapped env (a fresh budget, whatever its time limit); returns (success, steps).
    """
    raw = env.unwrapped
    steps = 0
    while steps < max_steps:
        _, _, _, _, info = raw.step(expert.act())
        steps += 1
        if info["is_success"]:
            return True, steps
    return False, steps
