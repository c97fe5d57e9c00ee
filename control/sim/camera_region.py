"""Where the camera may go (docs/spec.md "Camera"): within ``max_travel`` of its start xy, and never
more than ``max_approach`` closer to the region centre than the start (the original rule).

Ours: a move that would leave the region is projected onto it (the exact Euclidean
projection onto a disc minus a disc); the original cancelled the move.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CameraRegion:
    start_xy: tuple[float, float]
    centre_xy: tuple[float, float]
    max_travel_m: float
    max_approach_m: float

    @classmethod
    def of(cls, cfg) -> "CameraRegion":
        """The region of a ``WorldConfig``."""
        return cls(cfg.camera_start_xy, cfg.region_center_xy_m, cfg.camera_max_travel_m, cfg.camera_max_approach_m)

    @property
    def min_centre_distance_m(self) -> float:
        s, c = np.asarray(self.start_xy), np.asarray(self.centre_xy)
        return float(np.linalg.norm(s - c)) - self.max_approach_m

    def contains(self, xy: np.ndarray, tol: float = 1e-9) -> bool:
        xy = np.asarray(xy, dtype=float)
        return bool(
            np.linalg.norm(xy - self.start_xy) <= self.max_travel_m + tol
            and np.linalg.norm(xy - self.centre_xy) >= self.min_centre_distance_m - tol
        )

    def project(self, xy: np.ndarray) -> np.ndarray:
        """Nearest point of the region to ``xy`` (``xy`` itself when inside)."""
        q = np.asarray(xy, dtype=float)
        if self.contains(q):
            return q.copy()
        s, c = np.asarray(self.start_xy, dtype=float), np.asarray(self.centre_xy, dtype=float)
        r, rho = self.max_travel_m, self.min_centre_distance_m
        candidates = []
        # The boundary is made of an arc of each circle; the nearest point on each circle is
        # its radial projection, and where that falls off the arc the nearest is an arc end,
        # i.e. one of the circles' intersection points.
        for centre, radius in ((s, r), (c, rho)):
            d = q - centre
            n = np.linalg.norm(d)
            if n > 0:
                candidates.append(centre + radius * d / n)
        candidates.extend(_circle_intersections(s, r, c, rho))
        feasible = [p for p in candidates if self.contains(p, tol=1e-7)]
        if not feasible:  # degenerate (r = 0): the start is the only allowed point
            return s.copy()
        return min(feasible, key=lambda p: float(np.linalg.norm(p - q)))

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        """A point uniformly distributed over the region (rejection from the travel disc)."""
        s = np.asarray(self.start_xy, dtype=float)
        for _ in range(10_000):
            p = s + rng.uniform(-self.max_travel_m, self.max_travel_m, size=2)
            if self.contains(p):
                return p
        raise RuntimeError("CameraRegion.sample: region is (nearly) empty; check camera_max_travel_m")


def _circle_intersections(c0: np.ndarray, r0: float, c1: np.ndarray, r1: float) -> list[np.ndarray]:
    d = float(np.linalg.norm(c1 - c0))
    if d == 0 or d > r0 + r1 or d < abs(r0 - r1):
        return []
    a = (r0**2 - r1**2 + d**2) / (2 * d)
    h = np.sqrt(max(r0**2 - a**2, 0.0))
    mid = c0 + a * (c1 - c0) / d
    perp = np.array([-(c1 - c0)[1], (c1 - c0)[0]]) / d
    return [mid + h * perp, mid - h * perp]
