"""A random replay batch of the image agents' shapes (7-d observation, 2-d goal, 4-d action, 64x64x3 images)."""

import numpy as np

from control.agents import Batch


def image_batch(n: int = 32, seed: int = 0) -> Batch:
    rng = np.random.default_rng(seed)
    return Batch(obs=rng.uniform(-1, 1, (n, 7)).astype(np.float32), next_obs=rng.uniform(-1, 1, (n, 7)).astype(np.float32),
                 image=rng.integers(0, 255, (n, 64, 64, 3), dtype=np.uint8),
                 next_image=rng.integers(0, 255, (n, 64, 64, 3), dtype=np.uint8),
                 goal=rng.uniform(-1, 1, (n, 2)).astype(np.float32), action=rng.uniform(-1, 1, (n, 4)).astype(np.float32),
                 reward=-np.ones(n, np.float32), terminal=np.zeros(n, np.float32))
