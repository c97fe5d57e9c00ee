"""Box formats, converted in one place. ``box_xyxy``: (x1, y1, x2, y2) in pixels, the
torchvision format; ``bbox_xywh``: (x, y, w, h), the COCO format. Pixel convention: see
perception.camera."""

from __future__ import annotations

import numpy as np


def xyxy_to_xywh(box_xyxy: np.ndarray) -> np.ndarray:
    b = np.asarray(box_xyxy, dtype=float)
    return np.concatenate([b[..., :2], b[..., 2:] - b[..., :2]], axis=-1)


def xywh_to_xyxy(bbox_xywh: np.ndarray) -> np.ndarray:
    b = np.asarray(bbox_xywh, dtype=float)
    return np.concatenate([b[..., :2], b[..., :2] + b[..., 2:]], axis=-1)


def box_centre(box_xyxy: np.ndarray) -> np.ndarray:
    b = np.asarray(box_xyxy, dtype=float)
    return (b[..., :2] + b[..., 2:]) / 2


def box_area(box_xyxy: np.ndarray) -> np.ndarray:
    b = np.asarray(box_xyxy, dtype=float)
    return np.clip(b[..., 2] - b[..., 0], 0, None) * np.clip(b[..., 3] - b[..., 1], 0, None)


def iou_xyxy(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two boxes."""
    x1, y1 = max(a[0], b[0]), max(a[1], b[1])
    x2, y2 = min(a[2], b[2]), min(a[3], b[3])
    inter = max(0.0, x2 - x1) * max(0.0, y2 - y1)
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return float(inter / union) if union > 0 else 0.0


def mask_to_box_xyxy(mask: np.ndarray) -> np.ndarray | None:
    """Tight box of a boolean (H, W) mask in pixel-edge coordinates; None if the mask is empty."""
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    return np.array([cols[0], rows[0], cols[-1] + 1, rows[-1] + 1], dtype=float)
