"""Acting: the MuJoCo world (sim/), the gymnasium goal envs (envs/), the learner (agents/), the camera vocabulary
(camera.py), the scene-seed ranges (scenes.py) and the paper's experiments on top of them (experiments/)."""
