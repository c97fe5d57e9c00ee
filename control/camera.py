"""The camera policy: one vocabulary for who moves the camera, wherever that is said — the env's
``PushEnvConfig.camera_mode``, an architecture's ``ArchSpec.camera`` and the learner's
``AgentConfig.camera_override``.

A leaf module: it imports nothing of the project, so ``control.envs`` and ``control.agents`` both
import it without importing each other (control.agents never imports control.envs or control.sim).
Configs hold the enum; since it is a ``str``, JSON writes it as its value ("static", ...), and
``to_plain`` turns it into a plain ``str`` where a checkpoint is pickled (torch's weights-only loading
takes no enum).
"""

from __future__ import annotations

import enum
from typing import Iterable


class CameraPolicy(str, enum.Enum):
    STATIC = "static"
    """The camera is held still: its action is zero."""
    ACTIVE = "active"
    """The agent moves it: the camera action is executed as the policy gives it (its camera head)."""
    RANDOM = "random"
    """Moved uniformly at random: the executed camera action is uniform in [-1, 1]^2, whatever the policy outputs."""

    def __str__(self) -> str:
        return self.value

    def __format__(self, spec: str) -> str:
        return format(self.value, spec)

    @classmethod
    def parse(cls, value, *, name: str = "camera policy", allowed: Iterable[CameraPolicy] | None = None,
              optional: bool = False, legacy: bool = False, error: type[Exception] = ValueError) -> CameraPolicy | None:
        """``value`` (a CameraPolicy or its string value; None where ``optional``) as a CameraPolicy.
        ``legacy``: also take the names of before 81b3c5d (LEGACY_NAMES), as checkpoints and config.json
        files of that time store them. Anything else raises ``error`` naming ``name`` and the values it may take."""
        allowed = tuple(cls) if allowed is None else tuple(allowed)
        if value is None and optional:
            return None
        if legacy and isinstance(value, str) and value in LEGACY_NAMES:
            value = LEGACY_NAMES[value]
        try:
            policy = cls(value)
        except ValueError:
            policy = None
        if policy is not None and policy in allowed:
            return policy
        choices = ", ".join(repr(p.value) for p in allowed)
        hint = ""
        if isinstance(value, str) and value in LEGACY_NAMES:
            hint = f" ({value!r} is the old name of {LEGACY_NAMES[value].value!r})"
        raise error(f"{name} must be {'None or ' if optional else ''}one of {choices} "
                    f"(control.camera.CameraPolicy), got {value!r}{hint}")


#: The values, in order: ('static', 'active', 'random').
CAMERA_POLICIES: tuple[str, ...] = tuple(p.value for p in CameraPolicy)

#: The names before this vocabulary (81b3c5d, 2026-12-15): ArchSpec.camera was 'learned' / 'zero' / 'random',
#: AgentConfig.camera_override None / 'zero' / 'random' (checkpoints and config.json files written before it
#: keep them, e.g. results/cpu/rl/; docs/changelog.md).
LEGACY_NAMES: dict[str, CameraPolicy] = {"learned": CameraPolicy.ACTIVE, "zero": CameraPolicy.STATIC}


def to_plain(value):
    """``value`` with every CameraPolicy (in dicts, lists and tuples) replaced by its string value."""
    if isinstance(value, CameraPolicy):
        return value.value
    if isinstance(value, dict):
        return {k: to_plain(v) for k, v in value.items()}
    if type(value) in (list, tuple):
        return type(value)(to_plain(v) for v in value)
    return value
