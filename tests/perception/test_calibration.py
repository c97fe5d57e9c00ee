import numpy as np

from perception.detector import PiecewiseLinear, SimulatedDetector, SimulatedDetectorParams, Frame, paper_detection_curve
from perception.detector_train import _pav, calibrate, coco_ap, lr_at, TrainConfig


def test_pav_gives_the_monotone_least_squares_fit():
    np.testing.assert_allclose(_pav(np.array([0.1, 0.5, 0.3, 0.9]), np.ones(4)), [0.1, 0.4, 0.4, 0.9])
    np.testing.assert_allclose(_pav(np.array([3.0, 1.0, 2.0]), np.array([1.0, 1.0, 1.0]), increasing=False), [3, 1.5, 1.5])
    fit = _pav(np.random.default_rng(0).uniform(size=50), np.ones(50))
    assert np.all(np.diff(fit) >= -1e-12)


def test_calibration_recovers_a_known_detector():
    """Outcomes simulated from the paper's detector come back as its p(v) and sigma(v)."""
    truth = SimulatedDetectorParams(always_detect_first_frame=False,
                                    box_sigma_px=PiecewiseLinear((0.0, 1.0), (2.0, 0.0)))
    det = SimulatedDetector(truth)
    rng = np.random.default_rng(0)
    det.reset(rng)
    gt = np.array([20.0, 20.0, 31.0, 31.0])
    outcomes = []
    for v in rng.uniform(0, 1, 20_000):
        d = det.detect(Frame(np.zeros((64, 64, 3), np.uint8), gt, float(v)))
        outcomes.append({"visible_fraction": float(v), "detected": d.detected, "fired": d.detected,
                         "box_error_px": (d.box_xyxy - gt).tolist() if d.detected else None})
    fitted = calibrate(outcomes, score_threshold=0.9)
    assert fitted.false_fire_probability is None and fitted.false_fire_box_error_px == ()  # it never fired wrongly
    v = np.linspace(0.05, 0.95, 10)  # the bin centres: ~2000 outcomes each
    # Measured (seeds 0-3): at most 0.014 off at the bin centres; the binomial standard error of a
    # bin is at most sqrt(0.25 / 2000) = 0.011. 0.04 leaves room for that noise while a fit that is
    # off by 0.1 anywhere fails.
    assert np.max(np.abs(fitted.detection_probability(v) - paper_detection_curve()(v))) < 0.04
    assert np.all(np.diff(fitted.detection_probability.y) >= 0)
    s = fitted.box_sigma_px(np.array([0.25, 0.55, 0.85]))
    # measured: within 0.015 px of the truth
    np.testing.assert_allclose(s, 2.0 * (1 - np.array([0.25, 0.55, 0.85])), atol=0.05)
    assert fitted.always_detect_first_frame is False


def test_calibration_recovers_the_false_fires_of_a_detector_that_fires_on_wrong_boxes():
    """A detector that fires on a wrong box at rate f(v) (more often the more the cube is hidden) comes back with
    that f(v), its wrong boxes' errors as measured, and a simulated detector that fires wrongly as often."""
    from perception.detector_train import iou_xyxy

    errors = ((20.0, 0.0, 20.0, 0.0), (-15.0, 5.0, -15.0, 5.0))
    truth = SimulatedDetectorParams(always_detect_first_frame=False, box_sigma_px=PiecewiseLinear((0.0,), (0.0,)),
                                    false_fire_probability=PiecewiseLinear((0.0, 1.0), (0.08, 0.0)),
                                    false_fire_box_error_px=errors)
    gt = np.array([20.0, 20.0, 31.0, 31.0])

    def outcomes_of(params, n, seed):
        det, rng = SimulatedDetector(params), np.random.default_rng(seed)
        det.reset(rng)
        out = []
        for v in rng.uniform(0, 1, n):
            d = det.detect(Frame(np.zeros((64, 64, 3), np.uint8), gt, float(v)))
            hit = d.detected and iou_xyxy(d.box_xyxy, gt) >= 0.5
            out.append({"visible_fraction": float(v), "fired": d.detected, "detected": hit,
                        "box_error_px": (d.box_xyxy - gt).tolist() if d.detected else None})
        return out

    outcomes = outcomes_of(truth, 20_000, 0)
    fitted = calibrate(outcomes, score_threshold=0.9)
    v = np.linspace(0.05, 0.95, 10)
    # ~2000 outcomes a bin: binomial standard error <= sqrt(0.08 * 0.92 / 2000) = 0.006; a fit off by 0.04 fails
    assert np.max(np.abs(fitted.false_fire_probability(v) - truth.false_fire_probability(v))) < 0.02
    assert set(fitted.false_fire_box_error_px) == set(errors)
    assert np.all(fitted.detection_probability(v) + fitted.false_fire_probability(v) <= 1)
    again = outcomes_of(fitted, 20_000, 1)
    rate = lambda outs: np.mean([o["fired"] and not o["detected"] for o in outs])
    assert abs(rate(again) - rate(outcomes)) < 0.01  # both ~0.04 = the mean of f over v


def test_false_fires_never_happen_out_of_view_and_round_trip_through_json(tmp_path):
    import pytest

    params = SimulatedDetectorParams(detection_probability=PiecewiseLinear((0.0,), (0.0,)),
                                     false_fire_probability=PiecewiseLinear((0.0,), (0.5,)),
                                     false_fire_box_error_px=((9.0, 9.0, 9.0, 9.0),), always_detect_first_frame=False)
    det = SimulatedDetector(params)
    det.reset(np.random.default_rng(0))
    image = np.zeros((128, 128, 3), np.uint8)  # twice the calibration's resolution: errors scale with it
    assert not any(det.detect(Frame(image, None, 0.0)).detected for _ in range(200))
    gt = np.array([40.0, 40.0, 62.0, 62.0])
    boxes = [d.box_xyxy for d in (det.detect(Frame(image, gt, 0.0)) for _ in range(400)) if d.detected]
    assert 150 < len(boxes) < 250  # p(0) = 0, f = 0.5
    np.testing.assert_allclose(boxes[0], gt + 18.0)
    params.to_json(tmp_path / "c.json")
    assert SimulatedDetectorParams.from_json(tmp_path / "c.json") == params
    with pytest.raises(ValueError, match="must not exceed 1"):
        SimulatedDetectorParams(false_fire_probability=PiecewiseLinear((0.0,), (0.2,)), false_fire_box_error_px=((1, 1, 1, 1),))
    with pytest.raises(ValueError, match="need their box errors"):
        SimulatedDetectorParams(false_fire_probability=PiecewiseLinear((0.0,), (0.01,)))


def test_coco_ap_is_one_for_perfect_predictions_and_zero_for_none():
    gt = {"images": [{"id": i, "width": 64, "height": 64} for i in range(4)],
          "annotations": [{"id": i + 1, "image_id": i, "bbox": [10 + i, 10, 11, 11], "area": 121, "iscrowd": 0,
                           "category_id": 1} for i in range(3)],  # image 3 is a negative
          "categories": [{"id": 1, "name": "cube"}]}
    perfect = [{"image_id": i, "boxes": np.array([[10 + i, 10, 21 + i, 21]], float), "scores": np.array([0.99])}
               for i in range(3)] + [{"image_id": 3, "boxes": np.zeros((0, 4)), "scores": np.zeros(0)}]
    assert coco_ap(gt, perfect)["AP50"] == 1.0
    assert coco_ap(gt, [])["AP50"] == 0.0
    shifted = [{"image_id": i, "boxes": np.array([[30, 30, 41, 41]], float), "scores": np.array([0.99])} for i in range(3)]
    assert coco_ap(gt, shifted)["AP50"] == 0.0


def test_lr_schedule_warms_up_and_steps_after_heads_only():
    cfg = TrainConfig(epochs=10, lr=1e-3, schedule="step", heads_only_epochs=5, lr_after_heads=1e-4, warmup_iters=10)
    assert lr_at(cfg, 0, 100) < 1e-5 and abs(lr_at(cfg, 10, 100) - 1e-3) < 1e-12
    assert lr_at(cfg, 499, 100) == 1e-3 and lr_at(cfg, 500, 100) == 1e-4
    cos = TrainConfig(epochs=2, lr=1e-3, warmup_iters=0)
    assert lr_at(cos, 0, 10) == 1e-3 and lr_at(cos, 20, 10) < 1e-12


def test_non_finite_loss_stops_training_with_the_loss_values():
    import pytest
    import torch

    from perception.detector_train import NonFiniteLossError, train_one_epoch

    class Diverged(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.w = torch.nn.Parameter(torch.ones(1))

        def forward(self, images, targets):
            return {"loss_classifier": self.w * float("nan"), "loss_box_reg": self.w * 0.5}

    model = Diverged()
    loader = [([torch.zeros(3, 8, 8)], [{}])]
    with pytest.raises(NonFiniteLossError, match=r"loss_classifier=nan, loss_box_reg=0.5"):
        train_one_epoch(model, torch.optim.SGD(model.parameters(), lr=0.1), loader, TrainConfig(warmup_iters=0), 0, 0, 1)
