"""This project's task names in dm_control, and its state observation, for the scripts that run
dm_control beside `ddpg-pixels` (dmc-check.py, dmc-policy.py)."""

import numpy as np

# Our task name -> dm_control (domain, task).
TASKS = {
    "cartpole_swingup": ("cartpole", "swingup"),
    "cartpole_balance": ("cartpole", "balance"),
    "reacher_easy": ("reacher", "easy"),
    "reacher_hard": ("reacher", "hard"),
    "finger_spin": ("finger", "spin"),
    "cheetah_run": ("cheetah", "run"),
    "walker_walk": ("walker", "walk"),
    "ball_in_cup_catch": ("ball_in_cup", "catch"),
    "pendulum_swingup": ("pendulum", "swingup"),
}


def flat_obs(obs):
    """dm_control's observation dict as our state vector: its entries in order, flattened."""
    return np.concatenate([np.asarray(v, dtype=np.float64).ravel() for v in obs.values()])
