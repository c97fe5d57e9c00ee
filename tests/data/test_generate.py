import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from data.generate import (
    DatasetConfig, DatasetError, check_existing, finalize, generate, image_path, is_done, load_records, open_dataset,
    record_path,
)

CFG = DatasetConfig(n_train=10, n_val=4, seed=3)


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
            and p.parent.name in ("train", "val", "records")}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("ds")
    generate(CFG, root, workers=1)
    finalize(CFG, root, {"test": True})
    return root


def test_same_seed_gives_the_same_files_whatever_the_workers(dataset, tmp_path):
    generate(CFG, tmp_path, workers=2)
    assert _files(tmp_path) == _files(dataset)
    other = tmp_path / "other_seed"
    generate(replace(CFG, seed=4, n_train=3, n_val=0), other, workers=1)
    assert (other / "images/train/000000.png").read_bytes() != (dataset / "images/train/000000.png").read_bytes()


def test_interrupted_generation_resumes_without_duplicates_or_partial_files(dataset, tmp_path):
    generate(replace(CFG, n_train=4, n_val=0), tmp_path, workers=1)  # "interrupted" after 4 images
    (tmp_path / "images" / "train" / ".000005.png.tmp").write_bytes(b"half a png")  # a killed write
    record_path(tmp_path, 2).unlink()  # image written, record not yet: redone
    rendered = generate(CFG, tmp_path, workers=1)
    assert 2 in rendered and 0 not in rendered and len(rendered) == CFG.n_images - 3
    assert all(is_done(tmp_path, i) for i in range(CFG.n_images))
    (tmp_path / "images" / "train" / ".000005.png.tmp").unlink()
    assert _files(tmp_path) == _files(dataset)


def test_annotations_follow_the_negative_rule_and_hold_amodal_boxes(dataset):
    records = load_records(dataset, range(CFG.n_images))
    assert any(r["annotation"] is None for r in records) or all(r["amodal_area"] >= 50 for r in records)
    for r in records:
        positive = r["amodal_area"] >= CFG.min_amodal_area_px and r["visible_fraction"] >= CFG.min_visible_fraction
        assert (r["annotation"] is not None) == positive
        if positive:
            a = r["annotation"]
            assert a["bbox"] == r["amodal_bbox"] and a["iscrowd"] == 0 and a["area"] == r["amodal_area"]
            assert 0.1 <= a["visible_fraction"] <= 1.0
            x, y, w, h = a["bbox"]
            assert 0 <= x and 0 <= y and x + w <= 64 and y + h <= 64
        assert image_path(dataset, r).exists()


def test_coco_files_load_with_pycocotools_and_record_their_provenance(dataset):
    from pycocotools.coco import COCO

    for split, n in (("train", CFG.n_train), ("val", CFG.n_val)):
        coco = COCO(str(dataset / "annotations" / f"instances_{split}.json"))
        assert len(coco.getImgIds()) == n
        assert coco.loadCats(1)[0]["name"] == "cube"
        assert coco.dataset["info"]["test"] is True
    manifest = open_dataset(dataset, image_size_px=64)
    assert manifest["config"]["seed"] == CFG.seed


def test_random_cameras_cover_the_allowed_region(dataset):
    from control.sim import CameraRegion, WorldConfig

    region = CameraRegion.of(WorldConfig())
    cams = np.array([r["camera_position"][:2] for r in load_records(dataset, range(CFG.n_images))])
    assert all(region.contains(c, tol=1e-6) for c in cams)
    assert len({tuple(np.round(c, 4)) for c in cams}) == CFG.n_images


def test_bad_datasets_are_refused_with_the_fix(dataset, tmp_path):
    with pytest.raises(DatasetError, match="run `make dataset`"):
        open_dataset(tmp_path / "nothing")
    generate(replace(CFG, n_train=2, n_val=0), tmp_path, workers=1)
    with pytest.raises(DatasetError, match="incomplete"):
        open_dataset(tmp_path)
    with pytest.raises(DatasetError, match="128x128 are needed"):
        open_dataset(dataset, image_size_px=128)
    check_existing(CFG, tmp_path / "cfg")
    with pytest.raises(DatasetError, match="another configuration"):
        check_existing(replace(CFG, seed=9), tmp_path / "cfg")
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "dataset.json").write_text(json.dumps({"nope": 1}))
    with pytest.raises(DatasetError, match="not a well-formed dataset"):
        open_dataset(broken)


def test_the_cpu_preset_annotates_a_far_cube_in_plain_view_that_the_paper_rule_leaves_a_negative():
    """Image 9 of the cpu dataset (seed 0): the cube fully visible, 10 amodal pixels. The paper's 50-px rule made it a
    negative, which taught the detector to ignore every far cube (detection rate 0.0 under 50 px)."""
    from control.sim import PushWorld
    from data.generate import DATASET_PRESETS, render_example

    cpu = DATASET_PRESETS["cpu"]
    world = PushWorld(cpu.world)
    _, record = render_example(world, cpu, 9)
    assert record["visible_fraction"] == 1.0 and 5 <= record["amodal_area"] < 50
    assert record["annotation"] is not None and record["annotation"]["bbox"] == record["amodal_bbox"]
    _, as_paper = render_example(world, replace(cpu, min_amodal_area_px=50), 9)
    assert as_paper["annotation"] is None and as_paper["amodal_area"] == record["amodal_area"]
