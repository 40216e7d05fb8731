#!/usr/bin/env python3
"""Run a policy trained by `ddpg-pixels` in dm_control itself and print its returns.

The policy file (`policy.safetensors` in a checkpoint directory, see docs/policy-file.md) holds
the weights and a description of how to run them: the observation, the preprocessing, every
layer, the action repeat, the frame stack, the image size and the camera. This script reads it
with numpy alone (no torch, no safetensors package), loads the task with dm_control's
`suite.load`, and runs deterministic episodes the way `ddpg-pixels eval` does:

- state: dm_control's observation dict, flattened in order, as float32;
- pixels: the task's camera rendered at the policy's size, the last `frame_stack` frames stacked
  along the channel axis, oldest first (the first frame repeated after a reset);
- the action is held for `action_repeat` env steps (dm_control's `env.step`, each the task's own
  physics sub-steps), their rewards summed, until the episode's last step.

    python scripts/dmc-policy.py POLICY [--episodes N] [--seed S] [--look cheap|dmc] [--json]

POLICY is a policy.safetensors file, a checkpoint directory holding one, or a run directory
(its checkpoints/latest). Pixels are rendered in the look the file records (`env.look`):
`cheap` (shadowsize 0 and offsamples 0, what `look = auto` picks on a software renderer)
or `dmc` (the suite's own); `--look` sets it for files that do not record it (cheap if not
given) and must agree with a file that does. Episode k resets an env seeded with S + k, so the
same S gives the same episodes.
Run it with a Python that has dm_control 1.0.52 and MUJOCO_GL=egl (scripts/dmc-policy.sh sets
that up and runs `ddpg-pixels eval` beside it).
"""

import argparse
import json
import os
import struct
import sys
from collections import deque

import numpy as np
from dm_control import suite

from dmc_tasks import TASKS, flat_obs

METADATA_KEY = "ddpg_pixels"
FORMAT = "ddpg-pixels/policy"


def read_policy(path):
    """The tensors (float32 numpy arrays) and the JSON description of a policy file."""
    with open(path, "rb") as f:
        raw = f.read()
    if len(raw) < 8:
        raise ValueError(f"{path}: not a safetensors file (too short)")
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8 : 8 + n])
    meta = header.pop("__metadata__", {}) or {}
    if METADATA_KEY not in meta:
        raise ValueError(
            f"{path}: no '{METADATA_KEY}' description in its metadata (a file from an older "
            "run; `ddpg-pixels eval` still reads it with the run's config.toml)"
        )
    desc = json.loads(meta[METADATA_KEY])
    if desc.get("format") != FORMAT:
        raise ValueError(f"{path}: format {desc.get('format')!r}, expected {FORMAT!r}")
    data = raw[8 + n :]
    tensors = {}
    for name, t in header.items():
        if t["dtype"] != "F32":
            raise ValueError(f"{path}: tensor {name} is {t['dtype']}, expected F32")
        a, b = t["data_offsets"]
        tensors[name] = np.frombuffer(data[a:b], dtype="<f4").reshape(t["shape"])
    return tensors, desc


def conv2d(x, w, b, stride):
    """Valid (unpadded) convolution of x (C, H, W) with w (O, C, K, K), as im2col and one
    matrix product."""
    c, h, wd = x.shape
    o, _, k, _ = w.shape
    oh, ow = (h - k) // stride + 1, (wd - k) // stride + 1
    s = x.strides
    cols = np.lib.stride_tricks.as_strided(
        x, shape=(c, k, k, oh, ow), strides=(s[0], s[1], s[2], s[1] * stride, s[2] * stride)
    )
    y = w.reshape(o, c * k * k) @ cols.reshape(c * k * k, oh * ow)
    return (y + b[:, None]).reshape(o, oh, ow)


class Policy:
    """The deterministic policy a description and its tensors define."""

    def __init__(self, tensors, desc):
        self.w, self.d = tensors, desc
        arch = desc["architecture"]
        if arch.get("batch_norm"):
            raise ValueError("policies with batch norm (the paper preset) are not covered here")
        self.kind = desc["observation"]["kind"]
        self.arch = arch

    def _linear(self, x, layer):
        return self.w[layer["weight"]] @ x + self.w[layer["bias"]]

    def _trunk(self, x, t):
        x = self._linear(x, t["linear"])
        n = t["layer_norm"]
        x = (x - x.mean()) / np.sqrt(x.var() + n["eps"]) * self.w[n["weight"]] + self.w[n["bias"]]
        return np.tanh(x)

    def act(self, obs):
        """One observation (uint8 (C, H, W) for pixels, float32 (D,) for state) -> action."""
        if self.kind == "pixels":
            x = obs.astype(np.float32) / 255.0
            if self.d["preprocessing"]["pixel_range"] == "centered":
                x = x - 0.5
            for c in self.arch["encoder"]["convs"]:
                if c.get("padding", 0) != 0:
                    raise ValueError("padded convolutions are not covered here")
                x = np.maximum(conv2d(x, self.w[c["weight"]], self.w[c["bias"]], c["stride"]), 0)
            x = np.ascontiguousarray(x.transpose(1, 2, 0)).ravel()  # (H, W, C) order
            actor = self.arch["actor"]
            if actor["trunk"] is not None:
                x = self._trunk(x, actor["trunk"])
            elif self.arch["encoder"]["trunk"] is not None:
                x = self._trunk(x, self.arch["encoder"]["trunk"])
        else:
            x = s = obs.astype(np.float32)
            if self.arch["encoder"].get("trunk") is not None:
                for h in self.arch["encoder"].get("hidden", []):
                    x = self._linear(x, h)
                    x = np.where(x > 0, x, np.expm1(np.minimum(x, 0)))  # ELU
                x = self._trunk(x, self.arch["encoder"]["trunk"])
                if self.arch["encoder"].get("concat_state"):
                    x = np.concatenate([x, s])
        for h in self.arch["actor"]["hidden"]:
            x = np.maximum(self._linear(x, h), 0)
        return np.tanh(self._linear(x, self.arch["actor"]["output"]))


def policy_path(arg):
    if os.path.isdir(arg):
        for p in (
            os.path.join(arg, "policy.safetensors"),
            os.path.join(arg, "checkpoints", "latest", "policy.safetensors"),
        ):
            if os.path.isfile(p):
                return p
        raise ValueError(f"{arg}: no policy.safetensors in it or in its checkpoints/latest")
    if not os.path.isfile(arg):
        raise ValueError(f"{arg}: no such file or directory")
    return arg


def episode(env, policy, env_info):
    """One deterministic episode; returns its return."""
    repeat = env_info["action_repeat"]
    size, camera = env_info["image_size"], env_info["camera"]
    pixels = policy.kind == "pixels"
    frames = deque(maxlen=env_info["frame_stack"])

    def frame():
        return env.physics.render(size, size, camera_id=camera).transpose(2, 0, 1)

    ts = env.reset()
    if pixels:
        first = frame()
        frames.extend([first] * frames.maxlen)
    total = 0.0
    while not ts.last():
        obs = np.concatenate(frames, axis=0) if pixels else flat_obs(ts.observation)
        action = policy.act(obs).astype(np.float32).astype(np.float64)
        for _ in range(repeat):
            ts = env.step(action)
            total += ts.reward or 0.0
            if ts.last():
                break
        if pixels:
            frames.append(frame())
    return total


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("policy")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--look", choices=("cheap", "dmc"))
    p.add_argument("--json", action="store_true", help="print one JSON line")
    a = p.parse_args()
    if a.episodes < 1:
        p.error("--episodes must be at least 1")
    try:
        path = policy_path(a.policy)
        tensors, desc = read_policy(path)
        policy = Policy(tensors, desc)
    except (ValueError, KeyError, OSError, json.JSONDecodeError) as e:
        print(f"dmc-policy: {e}", file=sys.stderr)
        return 2
    env_info = desc["env"]
    if env_info.get("render_every_repeat"):
        print("dmc-policy: policies that see a frame per repeat are not covered", file=sys.stderr)
        return 2
    recorded = env_info.get("look")
    if recorded is not None and a.look is not None and a.look != recorded:
        print(f"dmc-policy: the policy was trained on the {recorded} look, not {a.look}",
              file=sys.stderr)
        return 2
    look = recorded or a.look or "cheap"
    task = env_info["task"]
    if task not in TASKS:
        print(f"dmc-policy: task {task} has no dm_control counterpart here", file=sys.stderr)
        return 2
    domain, name = TASKS[task]
    returns = []
    for k in range(a.episodes):
        env = suite.load(domain, name, task_kwargs={"random": a.seed + k})
        if look == "cheap":
            env.physics.model.vis.quality.shadowsize = 0
            env.physics.model.vis.quality.offsamples = 0
        returns.append(episode(env, policy, env_info))
    r = np.asarray(returns)
    std = float(r.std(ddof=1)) if len(r) > 1 else 0.0
    if a.json:
        print(json.dumps({
            "policy": path, "task": task, "obs": policy.kind, "look": look, "seed": a.seed,
            "mean": float(r.mean()), "std": std, "returns": [float(x) for x in r],
        }))
    else:
        print(f"{task} ({policy.kind}) in dm_control: {r.mean():.1f} +- {std:.1f} over "
              f"{len(r)} episodes (seeds {a.seed}-{a.seed + len(r) - 1}): "
              + ", ".join(f"{x:.1f}" for x in r))
    return 0


if __name__ == "__main__":
    sys.exit(main())
