"""Acting: the MuJoCo world (sim/), the gymnasium goal envs (envs/) and, later, the agents."""
