"""Render the detector's dataset: random-camera scenes of the distractor task with the cube's
amodal box (docs/spec.md "Detector", paper Sec. 3).

Layout of a dataset folder::

    images/{train,val}/000123.png     64x64 RGB
    records/000123.json               one per image, written atomically: the resume unit
    annotations/instances_{train,val}.json   COCO, written at the end
    dataset.json                      manifest, written last: its presence marks the set complete

Each image ``i`` has its own seed stream ``SeedSequence([seed, i])``: the same seed gives the same
files whatever the number of workers or interruptions. `build_dataset` is the whole stage (resume,
render, COCO files, checks, gallery); ``pipelines/dataset.py`` wires it to the command line.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from control.sim import CameraRegion, PushWorld, WorldConfig, sample_scene
from data.io import run_info, write_bytes
from perception.boxes import xyxy_to_xywh

CATEGORY = {"id": 1, "name": "cube", "supercategory": "object"}
FORMAT_VERSION = 1


class DatasetError(ValueError):
    """A dataset folder is missing, incomplete, malformed or of another configuration."""


@dataclass(frozen=True)
class DatasetConfig:
    n_train: int = 8000
    n_val: int = 2000
    seed: int = 0
    min_amodal_area_px: int = 50
    """Images whose cube covers fewer amodal pixels are negatives (no annotation): the paper's 50; the cpu and smoke
    presets annotate cubes down to 5 px, so that their detector learns to find far cubes in plain view (docs/deviations.md)."""
    min_visible_fraction: float = 0.1
    """...and so are images whose cube is less visible than this."""
    world: WorldConfig = field(default_factory=WorldConfig)

    def __post_init__(self) -> None:
        if self.n_train < 1 or self.n_val < 0:
            raise DatasetError(f"need n_train >= 1 and n_val >= 0, got {self.n_train} and {self.n_val}")
        if not 0 <= self.min_visible_fraction <= 1:
            raise DatasetError(f"min_visible_fraction must be in [0, 1], got {self.min_visible_fraction}")
        if self.min_amodal_area_px < 0:
            raise DatasetError("min_amodal_area_px must be >= 0")

    @property
    def n_images(self) -> int:
        return self.n_train + self.n_val

    def split_of(self, index: int) -> str:
        return "train" if index < self.n_train else "val"

    def to_dict(self) -> dict:
        d = asdict(self)
        return json.loads(json.dumps(d))  # tuples -> lists: what the JSON will hold


#: `make dataset PRESET=...`
DATASET_PRESETS = {
    "smoke": DatasetConfig(n_train=48, n_val=16, min_amodal_area_px=5),
    "cpu": DatasetConfig(n_train=8000, n_val=2000, min_amodal_area_px=5),
    "paper": DatasetConfig(n_train=8000, n_val=2000),
}


def image_rng(seed: int, index: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, index]))


def render_example(world: PushWorld, cfg: DatasetConfig, index: int) -> tuple[np.ndarray, dict]:
    """Image ``index`` and its record (scene, camera pose, cube view, annotation or None)."""
    rng = image_rng(cfg.seed, index)
    region = CameraRegion.of(cfg.world)
    scene = sample_scene(rng, cfg.world, with_distractors=True, camera_xy=region.sample(rng))
    world.reset(scene)
    image = world.render_rgb()
    view = world.cube_view()
    pose = world.camera_pose()
    positive = (view.amodal_pixels >= cfg.min_amodal_area_px and view.visible_fraction >= cfg.min_visible_fraction
                and view.amodal_box_xyxy is not None)
    annotation = None
    if positive:
        annotation = {
            "bbox": [float(x) for x in xyxy_to_xywh(view.amodal_box_xyxy)],
            "area": float(view.amodal_pixels),
            "iscrowd": 0,
            "category_id": CATEGORY["id"],
            "visible_fraction": float(view.visible_fraction),
            "modal_bbox": None if view.modal_box_xyxy is None else [float(x) for x in xyxy_to_xywh(view.modal_box_xyxy)],
            "amodal_area": int(view.amodal_pixels),
        }
    record = {
        "index": index,
        "split": cfg.split_of(index),
        "file_name": f"{cfg.split_of(index)}/{index:06d}.png",
        "width": image.shape[1],
        "height": image.shape[0],
        # ground truth kept with every image (negatives too): calibration and lifting use it
        "visible_fraction": float(view.visible_fraction),
        "amodal_area": int(view.amodal_pixels),
        "amodal_bbox": None if view.amodal_box_xyxy is None else [float(x) for x in xyxy_to_xywh(view.amodal_box_xyxy)],
        "cube_xyz": [float(x) for x in world.cube_pos],
        "camera_position": [float(x) for x in pose.position],
        "camera_rotation": [float(x) for x in pose.rotation.ravel()],
        "camera_fovy_deg": cfg.world.camera_fovy_deg,
        "n_distractors": scene.n_distractors,
        "annotation": annotation,
    }
    return image, record


def encode_png(image: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 6])
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def record_path(root: Path, index: int) -> Path:
    return root / "records" / f"{index:06d}.json"


def image_path(root: Path, record_or_file: dict | str) -> Path:
    name = record_or_file["file_name"] if isinstance(record_or_file, dict) else record_or_file
    return root / "images" / name


def is_done(root: Path, index: int) -> bool:
    """An image is done when its record exists; the PNG is written before the record."""
    return record_path(root, index).exists()


# Worker state (one PushWorld per process)
_WORLD: PushWorld | None = None
_CFG: DatasetConfig | None = None
_ROOT: Path | None = None


def _init_worker(cfg: DatasetConfig, root: str) -> None:
    global _WORLD, _CFG, _ROOT
    _CFG, _ROOT = cfg, Path(root)
    _WORLD = PushWorld(cfg.world)


def generate_one(index: int) -> int:
    assert _WORLD is not None and _CFG is not None and _ROOT is not None
    image, record = render_example(_WORLD, _CFG, index)
    write_bytes(image_path(_ROOT, record), encode_png(image))
    write_bytes(record_path(_ROOT, index), json.dumps(record, sort_keys=True).encode())
    return index


def generate(cfg: DatasetConfig, root: Path, workers: int = 2, progress: Any = None) -> list[int]:
    """Render every image not yet done (resume), with ``workers`` processes. Returns the
    indices rendered by this call. ``progress(n)`` is called after each image."""
    todo = [i for i in range(cfg.n_images) if not is_done(root, i)]
    if not todo:
        return []
    if workers <= 1:
        _init_worker(cfg, str(root))
        for i in todo:
            generate_one(i)
            if progress:
                progress(1)
        return todo
    import multiprocessing as mp

    # spawn: no GL or MuJoCo state is inherited from the parent
    ctx = mp.get_context("spawn")
    with ctx.Pool(workers, initializer=_init_worker, initargs=(cfg, str(root))) as pool:
        for _ in pool.imap_unordered(generate_one, todo, chunksize=16):
            if progress:
                progress(1)
    return todo


def load_records(root: Path, indices: Iterable[int]) -> list[dict]:
    return [json.loads(record_path(root, i).read_text()) for i in indices]


def coco_dict(cfg: DatasetConfig, records: list[dict], split: str, info: dict) -> dict:
    images, annotations = [], []
    for r in records:
        images.append({
            "id": r["index"], "file_name": r["file_name"], "width": r["width"], "height": r["height"],
            "visible_fraction": r["visible_fraction"], "amodal_area": r["amodal_area"], "amodal_bbox": r["amodal_bbox"],
            "cube_xyz": r["cube_xyz"], "camera_position": r["camera_position"], "camera_rotation": r["camera_rotation"],
            "camera_fovy_deg": r["camera_fovy_deg"], "n_distractors": r["n_distractors"],
        })
        if r["annotation"] is not None:
            annotations.append({"id": r["index"] + 1, "image_id": r["index"], **r["annotation"]})
    return {"info": {**info, "split": split}, "licenses": [], "categories": [CATEGORY], "images": images,
            "annotations": annotations}


def finalize(cfg: DatasetConfig, root: Path, info: dict) -> dict:
    """Write the COCO jsons from the records, then the manifest (last)."""
    summary = {}
    for split, indices in (("train", range(cfg.n_train)), ("val", range(cfg.n_train, cfg.n_images))):
        records = load_records(root, indices)
        coco = coco_dict(cfg, records, split, info)
        write_bytes(root / "annotations" / f"instances_{split}.json", json.dumps(coco).encode())
        summary[split] = {"images": len(coco["images"]), "annotations": len(coco["annotations"])}
    manifest = {"format_version": FORMAT_VERSION, "config": cfg.to_dict(), "info": info, "splits": summary,
                "image_size_px": cfg.world.image_size_px}
    write_bytes(root / "dataset.json", json.dumps(manifest, indent=2).encode())
    return manifest


def check_existing(cfg: DatasetConfig, root: Path) -> None:
    """Refuse to resume into a folder made with another configuration."""
    marker = root / "config.json"
    if marker.exists():
        old = json.loads(marker.read_text())
        if old != cfg.to_dict():
            diff = sorted(k for k in set(old) | set(cfg.to_dict()) if old.get(k) != cfg.to_dict().get(k))
            raise DatasetError(
                f"{root} holds a dataset of another configuration (differs in {diff}); choose another OUT "
                f"folder or delete it to regenerate"
            )
    else:
        write_bytes(marker, json.dumps(cfg.to_dict(), indent=2, sort_keys=True).encode())


def open_dataset(root: Path, image_size_px: int | None = None) -> dict:
    """Check a finished dataset folder and return its manifest; errors name the fix."""
    root = Path(root)
    manifest_path = root / "dataset.json"
    if not manifest_path.exists():
        hint = "it is incomplete: rerun `make dataset` to resume it" if (root / "records").exists() else "run `make dataset`"
        raise DatasetError(f"no finished dataset at {root} ({hint})")
    try:
        manifest = json.loads(manifest_path.read_text())
        size = int(manifest["image_size_px"])
        for split in ("train", "val"):
            if not (root / "annotations" / f"instances_{split}.json").exists():
                raise KeyError(f"annotations/instances_{split}.json")
    except (KeyError, ValueError, TypeError) as e:
        raise DatasetError(f"{root} is not a well-formed dataset ({e}); delete it and run `make dataset`") from None
    for split in ("train", "val"):
        ann = root / "annotations" / f"instances_{split}.json"
        try:
            coco = json.loads(ann.read_text())
            if not all(k in coco for k in ("images", "annotations", "categories")):
                raise ValueError("no images / annotations / categories")
        except ValueError as e:  # JSONDecodeError included: a truncated file
            raise DatasetError(
                f"{ann} is not a COCO file ({type(e).__name__}: {e}); rerun `make dataset` with the same preset: "
                f"it rewrites the COCO files from the per-image records") from None
    if image_size_px is not None and size != image_size_px:
        raise DatasetError(
            f"{root} has {size}x{size} images but {image_size_px}x{image_size_px} are needed; regenerate with "
            f"`make dataset` at that image size or point to a matching dataset"
        )
    return manifest


def validate_with_pycocotools(root: Path) -> dict:
    """Load both splits with pycocotools; check every file is there and every box is sane."""
    from pycocotools.coco import COCO
    import contextlib
    import io

    out = {}
    for split in ("train", "val"):
        with contextlib.redirect_stdout(io.StringIO()):
            coco = COCO(str(root / "annotations" / f"instances_{split}.json"))
        for img in coco.dataset["images"]:
            if not (root / "images" / img["file_name"]).exists():
                raise DatasetError(f"{root}: image {img['file_name']} is listed but missing; rerun `make dataset`")
        for ann in coco.dataset["annotations"]:
            x, y, w, h = ann["bbox"]
            if w <= 0 or h <= 0:
                raise DatasetError(f"{root}: annotation {ann['id']} has an empty box")
        out[split] = {"images": len(coco.getImgIds()), "annotations": len(coco.getAnnIds())}
    return out


def gallery(root: Path, out: Path, n: int = 24, seed: int = 0) -> None:
    """Sample val images (positives and negatives) with their amodal box and v."""
    import cv2

    coco = json.loads((root / "annotations" / "instances_val.json").read_text())
    by_image = {a["image_id"]: a for a in coco["annotations"]}
    images = coco["images"]
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(images), size=min(n, len(images)), replace=False)
    tiles = []
    for k in sorted(pick, key=lambda k: images[k]["visible_fraction"]):
        info = images[k]
        img = cv2.imread(str(root / "images" / info["file_name"]))
        big = cv2.resize(img, None, fx=3, fy=3, interpolation=cv2.INTER_NEAREST)
        ann = by_image.get(info["id"])
        if ann is not None:
            x, y, w, h = (np.array(ann["bbox"]) * 3).astype(int)
            cv2.rectangle(big, (x, y), (x + w - 1, y + h - 1), (0, 255, 0), 1)
        label = f"v={info['visible_fraction']:.2f}" + ("" if ann else " neg")
        strip = np.zeros((16, big.shape[1], 3), np.uint8)
        cv2.putText(strip, label, (3, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(np.concatenate([strip, big], axis=0))
    cols = 8
    while len(tiles) % cols:
        tiles.append(np.full_like(tiles[0], 255))
    rows = [np.concatenate(tiles[i : i + cols], axis=1) for i in range(0, len(tiles), cols)]
    sheet = np.concatenate(rows, axis=0)
    ok, buf = cv2.imencode(".png", sheet)
    write_bytes(out, buf.tobytes())


def build_dataset(cfg: DatasetConfig, root: Path, *, preset: str, workers: int = 2, gallery_path: Path | None = None,
                  progress: Callable[[int, int], Any] | None = None, log: Callable[[str], None] = print) -> dict:
    """The dataset stage: refuse a folder of another configuration, render every image not yet done
    (resume) with ``workers`` processes, write the COCO files and the manifest (its info records
    ``preset``), check both splits with pycocotools and draw a gallery (default <root>/gallery.png).
    ``progress(total, already_done)``: a bar with update(n) and close() (a context manager), or None.
    Returns the statistics it logs last (rendered now, seconds, images/s, splits, val negatives)."""
    import time

    root = Path(root)
    check_existing(cfg, root)
    done_before = sum(is_done(root, i) for i in range(cfg.n_images))
    log(f"dataset: {cfg.n_train} train + {cfg.n_val} val images, seed {cfg.seed} -> {root}"
        + (f" (resuming: {done_before} already done)" if done_before else ""))
    t0 = time.perf_counter()
    if progress is None:
        rendered = generate(cfg, root, workers=workers)
    else:
        with progress(cfg.n_images, done_before) as bar:
            rendered = generate(cfg, root, workers=workers, progress=bar.update)
    seconds = time.perf_counter() - t0
    # no command line in the info: the bytes must not depend on how the command was spelled
    finalize(cfg, root, run_info(description="occluded-push amodal cube dataset", seed=cfg.seed, preset=preset))
    counts = validate_with_pycocotools(root)
    gallery_path = Path(gallery_path) if gallery_path is not None else root / "gallery.png"
    gallery(root, gallery_path, seed=cfg.seed)
    stats = {"rendered_now": len(rendered), "seconds": round(seconds, 1),
             "images_per_s": round(len(rendered) / seconds, 1) if rendered else None, "splits": counts}
    records = load_records(root, range(cfg.n_train, cfg.n_images))
    stats["val_negatives"] = sum(r["annotation"] is None for r in records)
    log(json.dumps(stats, indent=1))
    log(f"done: {root}/annotations/instances_{{train,val}}.json, gallery {gallery_path}")
    return stats
