import gymnasium as gym
import numpy as np


def box(low, high, shape):
    """mbrl 0.2.0's SAC config builds the action space from lists (old gym's Box took them)."""
    return gym.spaces.Box(np.asarray(low, np.float32), np.asarray(high, np.float32), tuple(shape))
