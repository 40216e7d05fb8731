#!/usr/bin/env python3
"""Check a `ddpg-pixels trace` against dm_control itself.

The trace holds this project's env run from a seeded start under a fixed action sequence: the
model arrays a task may change at load or reset, the start state, and after every env step the
qpos, qvel, state observation and reward, plus 64x64 frames of camera 0 at a few steps
(raw RGB, row-major, `frame_SSSS.rgb`). This
script loads the same task in dm_control, copies the model arrays and the start state into its
physics, applies the same actions with dm_control's own step, and compares:

- qpos, qvel, observations and rewards, max |difference| (limit 1e-3), two ways: each env step
  alone, from our state before it (the check), and the whole episode free-running from the
  start state (reported with the first step past 1e-3: on another build of MuJoCo a chaotic
  system parts once contacts amplify round-off; on the same build nothing parts);
- camera 0's frames, rendered by dm_control at the one-step states: mean absolute difference
  per channel (limit 2 out of 255).

Prints a few lines per task and exits 1 when a limit of the check is exceeded.

    python scripts/dmc-check.py TRACE_DIR...

Run it with a Python that has dm_control 1.0.52 and MUJOCO_GL=egl; scripts/dmc-check.sh sets
that up and makes the traces. The mujoco bindings may be 4.0.1 (what dm_control 1.0.52 asks
for) or 3.17.0 (the engine build this project links): dm_control's struct indexer reads every
model and data field it knows, and the fields 3.17 lacks are given as None (which it skips, as
it skips non-array fields), so the check can run on the same engine build as ours.
"""

import json
import os
import sys

import mujoco
import numpy as np
from dm_control.mujoco.wrapper import core
from dm_control.mujoco.wrapper.mjbindings import sizes


def skip_missing_fields():
    """Fields dm_control's indexer knows and this mujoco build lacks, set to None on
    dm_control's wrappers; returns their names."""
    missing = []
    for struct, raw, wrapper in (
        ("mjmodel", mujoco.MjModel, core.MjModel),
        ("mjdata", mujoco.MjData, core.MjData),
    ):
        for field in sizes.array_sizes[struct]:
            if not hasattr(raw, field):
                setattr(wrapper, field, None)
                missing.append(field)
    return missing


MISSING_FIELDS = skip_missing_fields()

from dm_control import suite  # noqa: E402  (after the shim: suite.load builds indexers)
from dmc_tasks import TASKS, flat_obs  # noqa: E402

LIMIT_STATE = 1e-3
LIMIT_FRAME_MAD = 2.0


def load(tr):
    domain, task = TASKS[tr["task"]]
    env = suite.load(domain, task, task_kwargs={"random": 0})
    env.reset()
    physics = env.physics
    with physics.reset_context():
        for name, values in tr["model"].items():
            arr = getattr(physics.model, name)
            arr[...] = np.asarray(values, dtype=arr.dtype).reshape(arr.shape)
        set_state(physics, tr["start"])
    return env, physics


def set_state(physics, s):
    physics.data.qpos[:] = s["qpos"]
    physics.data.qvel[:] = s["qvel"]
    physics.data.qacc_warmstart[:] = s["qacc_warmstart"]


def state_at(tr, t):
    """Our state after env step t (0 = the start)."""
    if t == 0:
        return tr["start"]
    return {k: tr[k][t - 1] for k in ("qpos", "qvel", "qacc_warmstart")}


class Worst:
    def __init__(self):
        self.d = {"qpos": 0.0, "qvel": 0.0, "obs": 0.0, "reward": 0.0}
        self.at = dict.fromkeys(self.d, 0)
        self.first_over = None

    def note(self, key, step, ours, theirs):
        ours = np.asarray(ours, dtype=np.float64)
        d = float(np.max(np.abs(ours - theirs))) if ours.size else 0.0
        if d > self.d[key]:
            self.d[key], self.at[key] = d, step
        if d > LIMIT_STATE and self.first_over is None:
            self.first_over = step

    def note_step(self, tr, t, physics, ts):
        """Our record of env step t + 1 against dm_control's physics and time step after it."""
        step = t + 1
        self.note("qpos", step, tr["qpos"][t], physics.data.qpos)
        self.note("qvel", step, tr["qvel"][t], physics.data.qvel)
        self.note("obs", step, tr["obs"][t], flat_obs(ts.observation))
        self.note("reward", step, [tr["reward"][t]], np.asarray([ts.reward or 0.0]))

    def ok(self):
        return all(v <= LIMIT_STATE for v in self.d.values())

    def text(self):
        return "; ".join(f"{k} {self.d[k]:.1e} (step {self.at[k]})" for k in self.d)


def as_ctrl(action):
    """Our action as the control MuJoCo gets: the trace writes the f32 action's shortest
    decimal form, which read as f64 is not the f32's value; round it to f32 first, as our env
    hands `a as f64` to MuJoCo."""
    return np.asarray(action, dtype=np.float32).astype(np.float64)


def free_run(tr):
    """dm_control from our start state under our actions, with its own step."""
    env, physics = load(tr)
    w = Worst()
    w.note("obs", 0, tr["start"]["obs"], flat_obs(env.task.get_observation(physics)))
    for t, action in enumerate(tr["actions"]):
        ts = env.step(as_ctrl(action))
        step = t + 1
        w.note_step(tr, t, physics, ts)
        if ts.last():
            break
    return w


def one_steps(tr, trace_dir):
    """Each env step alone: dm_control's step from our state before it, against ours after it,
    and camera 0's frame there. Free-running trajectories of a chaotic system (a walker falling
    under random actions) part once contacts amplify round-off between two MuJoCo builds; this
    measures each step's own error."""
    env, physics = load(tr)
    w = Worst()
    frames = {}
    frame_steps = set(tr["frame_steps"])

    def frame(step):
        if step in frame_steps:
            theirs = physics.render(64, 64, camera_id=0).astype(np.float64)
            raw = np.fromfile(os.path.join(trace_dir, f"frame_{step:04d}.rgb"), dtype=np.uint8)
            ours = raw.reshape(theirs.shape).astype(np.float64)
            frames[step] = np.abs(ours - theirs).mean(axis=(0, 1))

    frame(0)
    for t, action in enumerate(tr["actions"]):
        set_state(physics, state_at(tr, t))
        physics.forward()
        physics.data.qacc_warmstart[:] = state_at(tr, t)["qacc_warmstart"]
        ts = env.step(as_ctrl(action))
        step = t + 1
        w.note_step(tr, t, physics, ts)
        frame(step)
        if ts.last():
            break
    return w, frames


def check(trace_dir):
    with open(os.path.join(trace_dir, "trace.json")) as f:
        tr = json.load(f)
    free = free_run(tr)
    single, frames = one_steps(tr, trace_dir)
    mad = max((float(v.max()) for v in frames.values()), default=0.0)
    ok = single.ok() and mad <= LIMIT_FRAME_MAD
    apart = "never" if free.first_over is None else f"at step {free.first_over}"
    rewarded = sum(1 for r in tr["reward"] if r > 0)
    print(f"{tr['task']}: {'ok' if ok else 'FAIL'}, {len(tr['actions'])} env steps, "
          f"{rewarded} with reward > 0")
    print(f"  one step at a time, max |diff|: {single.text()}")
    print(f"  free run, max |diff|: {free.text()}; past 1e-3 {apart}")
    print("  frames, MAD per channel (R G B) after step: " + ", ".join(
        f"{s}: {' '.join(f'{c:.2f}' for c in v)}" for s, v in sorted(frames.items())))
    return ok


def main():
    if len(sys.argv) < 2:
        print(__doc__, file=sys.stderr)
        return 2
    print(
        f"MuJoCo {mujoco.mj_versionString()} under dm_control"
        + (f" ({len(MISSING_FIELDS)} fields it knows are absent here)" if MISSING_FIELDS else "")
    )
    results = [check(d) for d in sys.argv[1:]]
    return 0 if all(results) else 1


if __name__ == "__main__":
    sys.exit(main())
