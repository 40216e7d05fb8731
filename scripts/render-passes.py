"""Where a 64x64 frame of camera 0 spends its time in MuJoCo's renderer, per suite model.

Renders each model's start pose in the cheap look (shadowsize 0, offsamples 0, the off-screen
buffer sized to the image, as `ddpg-pixels` renders), FRAMES frames per variant in each of
ROUNDS interleaved rounds (the median round is printed: timings drift on a shared machine), with MuJoCo's own Python
renderer on the same engine and GL driver, and again with the reflection pass, the skybox, or
both turned off (`mjRND_REFLECTION`, `mjRND_SKYBOX`). Those frames are not dm_control's look;
the differences say what each pass of that look costs. Also prints how many pixels each
variant changes, against the full look.

  MUJOCO_GL=egl VENV/bin/python scripts/render-passes.py .deps/dmc-suite [--frames N] [--rounds R]
      [MODEL...]

VENV: a venv with `mujoco` at the version this project links (scripts/dmc-check.sh makes one at
/tmp/dmc-check-venv-3.17.0). Pin it to one core (`taskset -c 1`) for one-core figures.
"""

import argparse
import os
import tempfile
import time

import mujoco
import numpy as np

MODELS = ["cartpole", "reacher", "finger", "cheetah", "walker", "ball_in_cup", "pendulum"]
REFLECTION, SKYBOX = mujoco.mjtRndFlag.mjRND_REFLECTION, mujoco.mjtRndFlag.mjRND_SKYBOX
# Each variant sets both flags: the scene keeps its flags from one frame to the next.
VARIANTS = {
    "full look": {REFLECTION: 1, SKYBOX: 1},
    "no reflection": {REFLECTION: 0, SKYBOX: 1},
    "no skybox": {REFLECTION: 1, SKYBOX: 0},
    "neither": {REFLECTION: 0, SKYBOX: 0},
}


def main():
    p = argparse.ArgumentParser()
    p.add_argument("suite", help="the dm_control suite folder (.deps/dmc-suite)")
    p.add_argument("models", nargs="*", default=MODELS)
    p.add_argument("--frames", type=int, default=300)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--size", type=int, default=64)
    a = p.parse_args()
    suite = os.path.abspath(a.suite)
    # MuJoCo appends its warnings (cheetah's settotalmass) to MUJOCO_LOG.TXT in the working
    # directory: keep that file out of the checkout.
    os.chdir(tempfile.mkdtemp(prefix="render-passes-"))
    print("| model | " + " | ".join(f"{v}, ms (pixels changed)" for v in VARIANTS) + " |")
    print("|---" * (len(VARIANTS) + 1) + "|")
    for name in a.models:
        m = mujoco.MjModel.from_xml_path(os.path.join(suite, name + ".xml"))
        m.vis.quality.shadowsize = 0
        m.vis.quality.offsamples = 0
        m.vis.global_.offwidth = a.size
        m.vis.global_.offheight = a.size
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        r = mujoco.Renderer(m, a.size, a.size)

        def frame(flags):
            r.update_scene(d, camera=0)
            for k, v in flags.items():
                r.scene.flags[k] = v
            return r.render()

        full = frame(VARIANTS["full look"]).copy()
        times = {v: [] for v in VARIANTS}
        for _ in range(a.rounds):
            for v, flags in VARIANTS.items():
                for _ in range(20):
                    frame(flags)
                t = time.perf_counter()
                for _ in range(a.frames):
                    frame(flags)
                times[v].append((time.perf_counter() - t) / a.frames * 1e3)
        cells = []
        for v, flags in VARIANTS.items():
            changed = int(np.any(frame(flags) != full, axis=2).sum())
            cells.append(f"{np.median(times[v]):.3f} ({changed})")
        print(f"| `{name}` | " + " | ".join(cells) + " |")
        r.close()


if __name__ == "__main__":
    main()
