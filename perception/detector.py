"""One Detector interface for the simulated detector used in training and the real
(Faster R-CNN) detector used at test time (paper Sec. 3, "implementation details").

A detector sees a ``Frame``: the 64x64 RGB image, plus the ground truth that only a
simulated detector may read (the cube's amodal box and visible fraction). It returns a
``Detection``. The env lifts the box centre to the table plane; it never constructs a
detector itself (it is injected).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from data.io import write_json


@dataclass(frozen=True)
class Frame:
    image: np.ndarray
    """uint8 (H, W, 3), rows top to bottom."""
    amodal_box_xyxy: np.ndarray | None = None
    """Ground truth (privileged): the cube's amodal box in pixels, None when out of view."""
    visible_fraction: float = 0.0
    """Ground truth (privileged): modal / amodal pixels of the cube."""


@dataclass(frozen=True)
class Detection:
    detected: bool
    box_xyxy: np.ndarray | None
    """Predicted amodal box (pixels); None when not detected."""
    score: float


MISS = Detection(False, None, 0.0)


@runtime_checkable
class Detector(Protocol):
    """What the env needs from a detector. ``reset`` starts an episode with the env's
    generator (a deterministic detector may ignore it); ``detect`` sees one frame."""

    def reset(self, rng: np.random.Generator) -> None: ...

    def detect(self, frame: Frame) -> Detection: ...


# ---------------------------------------------------------------------------- curves
@dataclass(frozen=True)
class PiecewiseLinear:
    """y(v) on v in [0, 1], linear between knots, constant beyond the end knots."""

    v: tuple[float, ...]
    y: tuple[float, ...]

    def __post_init__(self) -> None:
        if len(self.v) != len(self.y) or len(self.v) < 1:
            raise ValueError(f"curve needs matching, non-empty knot lists; got {len(self.v)} v and {len(self.y)} y")
        if any(b <= a for a, b in zip(self.v, self.v[1:])):
            raise ValueError(f"curve knots v must be strictly increasing, got {self.v}")
        if not all(math.isfinite(x) for x in (*self.v, *self.y)):
            raise ValueError("curve knots must be finite")

    def __call__(self, v: float | np.ndarray) -> float | np.ndarray:
        return np.interp(v, self.v, self.y)


def paper_detection_curve(slope: float = 4.6, gain: float = 0.1, offset: float = 0.9) -> PiecewiseLinear:
    """p(v) = min(slope v, gain v + offset) (paper Sec. 3), exactly, as knots."""
    v_break = offset / (slope - gain)
    if not 0 < v_break < 1:
        raise ValueError(f"p(v) = min({slope} v, {gain} v + {offset}) must break inside (0, 1); it breaks at {v_break}")
    return PiecewiseLinear((0.0, v_break, 1.0), (0.0, slope * v_break, min(slope, gain + offset)))


def paper_sigma_curve(sigma_px: float = 1.0) -> PiecewiseLinear:
    """Box noise std sigma (1 - v) per coordinate (docs/spec.md): none on a fully visible cube."""
    return PiecewiseLinear((0.0, 1.0), (sigma_px, 0.0))


@dataclass(frozen=True)
class SimulatedDetectorParams:
    """The simulated detector's behaviour; loadable from JSON so a calibrated curve
    (fitted against the real detector) can replace the paper's."""

    detection_probability: PiecewiseLinear = field(default_factory=paper_detection_curve)
    """p(v): probability of a detection at visible fraction v."""
    box_sigma_px: PiecewiseLinear = field(default_factory=paper_sigma_curve)
    """sigma(v): std of the Gaussian noise on each box coordinate, pixels at image_size_px."""
    always_detect_first_frame: bool = True
    """The original detected the cube on every episode's first frame (when it is in view)."""
    image_size_px: int = 64
    """Resolution the sigma curve is expressed at; other resolutions scale it."""
    source: str = "paper"
    """Where these numbers come from (e.g. 'paper', or the calibration run)."""
    false_fire_probability: PiecewiseLinear | None = None
    """f(v): probability that, instead of the cube, the detector fires on a wrong box (IoU < 0.5 with the cube) while
    the cube is in view; None: it never does (the paper's detector). p(v) + f(v) <= 1."""
    false_fire_box_error_px: tuple[tuple[float, float, float, float], ...] = ()
    """The measured wrong fires' boxes minus the cube's amodal box (x1, y1, x2, y2, pixels at image_size_px): a wrong
    fire draws one of them uniformly."""

    def __post_init__(self) -> None:
        p = np.asarray(self.detection_probability.y)
        if np.any(p < 0) or np.any(p > 1):
            raise ValueError(f"detection probabilities must lie in [0, 1], got {p.tolist()}")
        if self.false_fire_probability is not None:
            f = self.false_fire_probability
            if not self.false_fire_box_error_px:
                raise ValueError("false fires need their box errors (false_fire_box_error_px), measured by `make detector`")
            if any(len(e) != 4 or not all(math.isfinite(x) for x in e) for e in self.false_fire_box_error_px):
                raise ValueError("false_fire_box_error_px holds (x1, y1, x2, y2) offsets, four finite numbers each")
            if np.any(np.asarray(f.y) < 0):
                raise ValueError(f"false-fire probabilities must be >= 0, got {list(f.y)}")
            knots = np.union1d(f.v, self.detection_probability.v)
            total = self.detection_probability(knots) + f(knots)
            if np.any(total > 1 + 1e-9):
                raise ValueError(f"p(v) + f(v) must not exceed 1; it reaches {float(total.max()):.3f}")
        if np.any(np.asarray(self.box_sigma_px.y) < 0):
            raise ValueError("box noise sigma must be >= 0")
        if self.image_size_px < 1:
            raise ValueError("image_size_px must be >= 1")

    def to_json(self, path: str | Path) -> None:
        """Write atomically (temp file + rename)."""
        write_json(path, asdict(self))

    @classmethod
    def from_dict(cls, d: dict, source: str = "") -> "SimulatedDetectorParams":
        """From the dict `to_json` writes (``asdict``), e.g. the ``params`` a training record keeps.
        Raises KeyError, TypeError or ValueError on another dict."""
        return cls(
            detection_probability=PiecewiseLinear(tuple(d["detection_probability"]["v"]), tuple(d["detection_probability"]["y"])),
            box_sigma_px=PiecewiseLinear(tuple(d["box_sigma_px"]["v"]), tuple(d["box_sigma_px"]["y"])),
            always_detect_first_frame=bool(d.get("always_detect_first_frame", True)),
            image_size_px=int(d.get("image_size_px", 64)),
            source=str(d.get("source", source)),
            false_fire_probability=(None if d.get("false_fire_probability") is None else PiecewiseLinear(
                tuple(d["false_fire_probability"]["v"]), tuple(d["false_fire_probability"]["y"]))),
            false_fire_box_error_px=tuple(tuple(float(x) for x in e) for e in d.get("false_fire_box_error_px", ())),
        )

    @classmethod
    def from_json(cls, path: str | Path) -> "SimulatedDetectorParams":
        """The file `to_json` wrote. Raises FileNotFoundError, or ValueError in one line naming ``path`` and what
        is wrong with it: not a readable file, not JSON, not a JSON object, a missing key, or curves of the wrong
        shape."""
        path = Path(path)
        expected = "expected detection_probability{v,y} and box_sigma_px{v,y} as SimulatedDetectorParams.to_json writes"
        try:
            text = path.read_text()
        except FileNotFoundError:
            raise FileNotFoundError(f"{path}: no simulated-detector calibration here; `make detector` writes one") from None
        except (OSError, UnicodeDecodeError) as e:
            what = "not a readable file" if isinstance(e, OSError) else "not JSON (not even text)"
            raise ValueError(f"{path} is not a simulated-detector calibration: {what} ({type(e).__name__})") from None
        try:
            d = json.loads(text)
        except json.JSONDecodeError as e:
            raise ValueError(f"{path} is not a simulated-detector calibration: not JSON ({e}); {expected}") from None
        if not isinstance(d, dict):
            raise ValueError(f"{path} is not a simulated-detector calibration: not a JSON object "
                             f"(a {type(d).__name__}); {expected}")
        try:
            return cls.from_dict(d, source=str(path))
        except KeyError as e:
            raise ValueError(f"{path} is not a simulated-detector calibration: missing key {e}; {expected}") from None
        except (TypeError, ValueError) as e:
            raise ValueError(f"{path} is not a simulated-detector calibration: wrong shape ({e}); {expected}") from None


class SimulatedDetector:
    """Detects with probability p(v) and returns the amodal box plus N(0, sigma(v)) noise
    per coordinate (paper Sec. 3); where the params model false fires, it fires with probability f(v) on a wrong box
    instead (the cube's box moved by one of the real detector's measured wrong-fire errors). Randomness comes from
    the generator given at reset."""

    def __init__(self, params: SimulatedDetectorParams | None = None):
        self.params = params or SimulatedDetectorParams()
        self._rng: np.random.Generator | None = None
        self._first = True

    def reset(self, rng: np.random.Generator) -> None:
        self._rng = rng
        self._first = True

    def detect(self, frame: Frame) -> Detection:
        if self._rng is None:
            raise RuntimeError("SimulatedDetector.detect called before reset(rng)")
        first, self._first = self._first, False
        # Draw both numbers on every call so the stream does not depend on the outcome.
        u = self._rng.uniform()
        noise = self._rng.normal(size=4)
        false_fires = self.params.false_fire_probability
        # (a third number only where false fires are modelled: the paper's detector keeps its stream)
        wrong = None if false_fires is None else int(self._rng.integers(len(self.params.false_fire_box_error_px)))
        if frame.amodal_box_xyxy is None:  # out of view: nothing to detect (the real one does not fire there either)
            return MISS
        v = float(frame.visible_fraction)
        p = float(self.params.detection_probability(v))
        scale = frame.image.shape[0] / self.params.image_size_px
        if (first and self.params.always_detect_first_frame) or u < p:
            sigma = float(self.params.box_sigma_px(v)) * scale
            box = np.asarray(frame.amodal_box_xyxy, dtype=float) + sigma * noise
            return Detection(True, box, 1.0)
        if false_fires is not None and u < p + float(false_fires(v)):
            error = np.asarray(self.params.false_fire_box_error_px[wrong], dtype=float) * scale
            return Detection(True, np.asarray(frame.amodal_box_xyxy, dtype=float) + error, 1.0)
        return MISS
