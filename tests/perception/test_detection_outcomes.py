"""The inputs of the calibration: IoU and the per-image outcomes of detector predictions, on
hand-made predictions and COCO records whose answers are known."""

import numpy as np
import pytest

from perception.detector_train import iou_xyxy, per_image_outcomes


@pytest.mark.parametrize(
    "a,b,expected",
    [
        ([0, 0, 10, 10], [0, 0, 10, 10], 1.0),
        ([0, 0, 10, 10], [5, 0, 15, 10], 50 / 150),  # half overlap
        ([0, 0, 10, 10], [2, 2, 8, 8], 36 / 100),  # contained
        ([0, 0, 10, 10], [10, 0, 20, 10], 0.0),  # touching edges
        ([0, 0, 10, 10], [30, 30, 40, 40], 0.0),  # disjoint
        ([0, 0, 4, 2], [2, 1, 6, 3], 2 / 14),  # overlap in x and y
        ([3, 3, 3, 3], [3, 3, 3, 3], 0.0),  # empty boxes: no union
    ],
)
def test_iou_of_known_box_pairs(a, b, expected):
    a, b = np.array(a, float), np.array(b, float)
    assert iou_xyxy(a, b) == pytest.approx(expected)
    assert iou_xyxy(b, a) == pytest.approx(expected)


# A camera 1 m above the origin looking straight down (MuJoCo axes: camera x = world x, camera y =
# world y, looking along -z), 64 px, fovy 90 deg: focal 32 px. On the plane z = 0.5 (depth 0.5 m)
# one pixel is 0.5 / 32 = 1/64 m.
PLANE_Z = 0.5
M_PER_PX = 0.5 / 32
CUBE = [0.1, -0.05, PLANE_Z]  # projects to (32 + 32 * 0.1 / 0.5, 32 + 32 * 0.05 / 0.5) = (38.4, 35.2)
GT = np.array([33.4, 30.2, 43.4, 40.2])  # 10 x 10 px amodal box centred there


def _image(i, v=0.8, in_view=True):
    return {"id": i, "file_name": f"{i}.png", "width": 64, "height": 64, "visible_fraction": v,
            "amodal_bbox": [GT[0], GT[1], GT[2] - GT[0], GT[3] - GT[1]] if in_view else None,
            "cube_xyz": CUBE, "camera_position": [0.0, 0.0, 1.0], "camera_rotation": np.eye(3).ravel().tolist(),
            "camera_fovy_deg": 90.0}


def _pred(i, boxes, scores):
    return {"image_id": i, "boxes": np.array(boxes, float).reshape(-1, 4), "scores": np.array(scores, float)}


def test_per_image_outcomes_of_known_predictions():
    shift = lambda dx: (GT + [dx, 0, dx, 0]).tolist()
    coco = {"images": [_image(1, 0.9), _image(2, 0.7), _image(3, 0.5), _image(4, 0.3), _image(5, 0.2),
                       _image(6, in_view=False), _image(7, 0.6)], "annotations": []}
    preds = [
        _pred(1, [GT.tolist(), [0, 0, 5, 5]], [0.99, 0.98]),  # exact; only the top box counts
        _pred(2, [shift(2.0)], [0.95]),  # IoU 80 / 120 = 2/3: a detection 2 px off
        _pred(3, [shift(6.0)], [0.97]),  # IoU 40 / 160 = 0.25: fires, but wrong
        _pred(4, [GT.tolist()], [0.4]),  # right box under the threshold: no detection
        _pred(5, [], []),  # nothing at all
        _pred(6, [GT.tolist()], [0.99]),  # cube out of view: no record
        _pred(7, [GT.tolist()], [0.5]),  # exactly at the threshold: fires
    ]
    out = per_image_outcomes(coco, preds, score_threshold=0.5, lift_plane_z=PLANE_Z)
    by_id = {o["image_id"]: o for o in out}
    assert sorted(by_id) == [1, 2, 3, 4, 5, 7]
    assert [by_id[i]["visible_fraction"] for i in (1, 2, 3, 4, 5, 7)] == [0.9, 0.7, 0.5, 0.3, 0.2, 0.6]

    o = by_id[1]
    assert o["fired"] and o["detected"] and o["iou"] == pytest.approx(1.0) and o["score"] == pytest.approx(0.99)
    np.testing.assert_allclose(o["box_error_px"], [0, 0, 0, 0], atol=1e-9)
    assert o["lift_error_m"] == pytest.approx(0.0, abs=1e-9)

    o = by_id[2]
    assert o["fired"] and o["detected"] and o["iou"] == pytest.approx(2 / 3)
    np.testing.assert_allclose(o["box_error_px"], [2, 0, 2, 0], atol=1e-9)  # predicted minus true
    assert o["lift_error_m"] == pytest.approx(2 * M_PER_PX)

    o = by_id[3]
    assert o["fired"] and not o["detected"] and o["iou"] == pytest.approx(0.25)
    np.testing.assert_allclose(o["box_error_px"], [6, 0, 6, 0], atol=1e-9)
    assert o["lift_error_m"] == pytest.approx(6 * M_PER_PX)

    o = by_id[4]
    assert not o["fired"] and not o["detected"] and o["iou"] == 0.0 and o["score"] == pytest.approx(0.4)
    assert o["box_error_px"] is None and o["lift_error_m"] is None

    o = by_id[5]
    assert not o["fired"] and not o["detected"] and o["score"] == 0.0 and o["box_error_px"] is None

    o = by_id[7]
    assert o["fired"] and o["detected"], "a top score equal to the threshold is a detection"


def test_the_iou_match_threshold_decides_what_is_a_detection():
    coco = {"images": [_image(1)], "annotations": []}
    preds = [_pred(1, [(GT + [2.0, 0, 2.0, 0]).tolist()], [0.99])]  # IoU 2/3
    assert per_image_outcomes(coco, preds, 0.5, PLANE_Z, iou_match=0.6)[0]["detected"]
    o = per_image_outcomes(coco, preds, 0.5, PLANE_Z, iou_match=0.7)[0]
    assert o["fired"] and not o["detected"]


def test_threshold_sweep_counts_detections_wrong_fires_and_fires_out_of_view():
    from perception.detector_train import threshold_sweep

    shift = lambda dx: (GT + [dx, 0, dx, 0]).tolist()
    coco = {"images": [_image(1, 0.9), _image(2, 0.2), _image(3, 0.5), _image(4, in_view=False),
                       _image(5, in_view=False)], "annotations": []}
    preds = [_pred(1, [GT.tolist()], [0.99]),  # right, high score
             _pred(2, [GT.tolist()], [0.6]),  # right, low score, barely visible
             _pred(3, [shift(6.0)], [0.8]),  # wrong box
             _pred(4, [GT.tolist()], [0.97]),  # a fire with the cube out of view
             _pred(5, [], [])]
    rows = {r["threshold"]: r for r in threshold_sweep(coco, preds, PLANE_Z, thresholds=(0.5, 0.9, 0.98))}
    assert rows[0.5]["detection_rate"] == pytest.approx(2 / 3) and rows[0.5]["wrong_fire_rate"] == pytest.approx(1 / 3)
    assert rows[0.5]["detection_rate_v_at_least_0.3"] == pytest.approx(1 / 2)
    assert rows[0.5]["fire_out_of_view_rate"] == pytest.approx(1 / 2) and rows[0.5]["precision"] == pytest.approx(2 / 4)
    assert rows[0.9]["detection_rate"] == pytest.approx(1 / 3) and rows[0.9]["wrong_fire_rate"] == 0
    assert rows[0.9]["precision"] == pytest.approx(1 / 2)  # the out-of-view fire at 0.97 remains
    assert rows[0.98]["precision"] == 1.0 and rows[0.98]["fire_out_of_view_rate"] == 0
    assert rows[0.98]["lift_error_m_median"] == pytest.approx(0.0, abs=1e-9)


def test_detection_by_size_bins_the_fully_visible_cubes_by_amodal_area():
    from perception.detector_train import detection_by_size

    small = {**_image(2, 1.0), "amodal_bbox": [30.0, 30.0, 5.0, 6.0]}  # 30 px
    coco = {"images": [_image(1, 1.0), small, _image(3, 0.5)], "annotations": []}  # image 1: 10 x 10 = 100 px
    outcomes = [{"image_id": 1, "visible_fraction": 1.0, "detected": True},
                {"image_id": 2, "visible_fraction": 1.0, "detected": False},
                {"image_id": 3, "visible_fraction": 0.5, "detected": False}]  # below min_visible: left out
    rows = {r["area_px_low"]: r for r in detection_by_size(coco, outcomes, min_visible=0.9)}
    assert (rows[25]["n"], rows[25]["detection_rate"]) == (1, 0.0)
    assert (rows[100]["n"], rows[100]["detection_rate"]) == (1, 1.0)
    assert rows[0]["n"] == 0 and rows[0]["detection_rate"] is None and rows[200]["area_px_high"] is None
