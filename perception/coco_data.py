"""The amodal COCO dataset as a torch Dataset for torchvision detection models."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from perception.boxes import xywh_to_xyxy


class CocoCubeDataset(torch.utils.data.Dataset):
    """Images of one split with their amodal cube boxes; ``flip`` mirrors at random (train)."""

    def __init__(self, root: str | Path, split: str, flip: bool = False, seed: int = 0, indices: list[int] | None = None):
        self.root = Path(root)
        path = self.root / "annotations" / f"instances_{split}.json"
        if not path.exists():
            raise FileNotFoundError(f"{path} is missing; run `make dataset`")
        self.coco = json.loads(path.read_text())
        self.images = self.coco["images"]
        if indices is not None:
            self.images = [self.images[i] for i in indices]
        self.boxes: dict[int, list] = {}
        for a in self.coco["annotations"]:
            self.boxes.setdefault(a["image_id"], []).append(a["bbox"])
        self.flip = flip
        self.rng = np.random.default_rng(seed)
        self.split = split

    def __len__(self) -> int:
        return len(self.images)

    def load_image(self, i: int) -> np.ndarray:
        return np.asarray(Image.open(self.root / "images" / self.images[i]["file_name"]).convert("RGB"))

    def __getitem__(self, i: int):
        return self.get(i, flip=bool(self.flip and self.rng.uniform() < 0.5))

    def get(self, i: int, flip: bool = False):
        """Image ``i`` and its target, mirrored left-right when ``flip`` (the training loop draws the flips
        itself, from the seed and the epoch, so that a resumed run sees the same ones)."""
        info = self.images[i]
        image = torch.from_numpy(self.load_image(i).copy()).permute(2, 0, 1).float().div_(255.0)
        boxes = torch.as_tensor(xywh_to_xyxy(np.array(self.boxes.get(info["id"], []), dtype=np.float32).reshape(-1, 4)),
                                dtype=torch.float32)
        if flip:
            image = image.flip(-1)
            w = image.shape[-1]
            boxes = torch.stack([w - boxes[:, 2], boxes[:, 1], w - boxes[:, 0], boxes[:, 3]], dim=1) if len(boxes) else boxes
        target = {"boxes": boxes, "labels": torch.ones(len(boxes), dtype=torch.int64), "image_id": int(info["id"])}
        return image, target


def collate(batch):
    return tuple(zip(*batch))
