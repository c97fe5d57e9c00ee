"""The architectures of the paper (Sec. 3, Fig. 1) as plain data: what each network reads and which
heads it has, and who moves its camera. ``networks`` builds them; ``config`` checks a name against
them. Imports neither (nor anything of the project but the camera vocabulary)."""

from __future__ import annotations

from dataclasses import dataclass

from control.camera import CameraPolicy


@dataclass(frozen=True)
class ArchSpec:
    features: str
    """'object_centric', 'absolute', 'no_estimate' or 'plain'."""
    image: bool
    """Does the network see the image at all (actor and critic)?"""
    actor: str
    """'full': image embedding added to the trunk, both heads see it; 'abstr': the gripper head
    sees the vector trunk only, the camera head trunk + image; 'gripper': one gripper head
    (trunk + image if image); 'plain': one head for the whole action."""
    camera: CameraPolicy
    """ACTIVE: the camera head's action is executed; STATIC: the camera action is zero, exploration
    included; RANDOM: the executed camera action is uniform random (control.camera.CameraPolicy)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "camera", CameraPolicy.parse(self.camera, name="ArchSpec.camera"))


ARCHITECTURES: dict[str, ArchSpec] = {
    "cam-active-full": ArchSpec("object_centric", True, "full", CameraPolicy.ACTIVE),
    "cam-active-abstr": ArchSpec("object_centric", True, "abstr", CameraPolicy.ACTIVE),
    "cam-static": ArchSpec("object_centric", True, "gripper", CameraPolicy.STATIC),
    "cam-static-absolute": ArchSpec("absolute", True, "gripper", CameraPolicy.STATIC),
    "cam-static-image": ArchSpec("no_estimate", True, "gripper", CameraPolicy.STATIC),
    "cam-random": ArchSpec("object_centric", True, "gripper", CameraPolicy.RANDOM),
    # beyond the paper: no image, one MLP (the learner's proof on state, or any goal env)
    "state": ArchSpec("object_centric", False, "plain", CameraPolicy.ACTIVE),
    "state-plain": ArchSpec("plain", False, "plain", CameraPolicy.ACTIVE),
}
