import json

import numpy as np
import pytest

from perception.detector import (
    Detector,
    Frame,
    PiecewiseLinear,
    SimulatedDetector,
    SimulatedDetectorParams,
    paper_detection_curve,
)

IMAGE = np.zeros((64, 64, 3), np.uint8)
BOX = np.array([20.0, 20.0, 31.0, 31.0])


def test_paper_curve_values():
    p = paper_detection_curve()
    for v, expected in [(0.0, 0.0), (0.1, 0.46), (0.2, 0.92), (0.5, 0.95), (1.0, 1.0)]:
        assert p(v) == pytest.approx(min(4.6 * v, 0.1 * v + 0.9))
        assert p(v) == pytest.approx(expected)


def test_simulated_detector_satisfies_detector_protocol():
    assert isinstance(SimulatedDetector(), Detector)


@pytest.mark.parametrize("v", [0.05, 0.15, 0.5])
def test_detection_rate_follows_p_of_v(v):
    det = SimulatedDetector(SimulatedDetectorParams(always_detect_first_frame=False))
    det.reset(np.random.default_rng(0))
    n = 20_000
    hits = sum(det.detect(Frame(IMAGE, BOX, v)).detected for _ in range(n))
    p = min(4.6 * v, 0.1 * v + 0.9)
    assert abs(hits / n - p) < 4 * np.sqrt(p * (1 - p) / n)


def test_box_noise_std_is_sigma_times_one_minus_v():
    det = SimulatedDetector(SimulatedDetectorParams(always_detect_first_frame=False))
    det.reset(np.random.default_rng(1))
    v = 0.6
    boxes = np.array([d.box_xyxy for d in (det.detect(Frame(IMAGE, BOX, v)) for _ in range(20_000)) if d.detected])
    err = boxes - BOX
    assert np.abs(err.mean(axis=0)).max() < 0.02
    np.testing.assert_allclose(err.std(axis=0), 1.0 * (1 - v), rtol=0.05)


def test_fully_visible_cube_gets_no_noise():
    det = SimulatedDetector()
    det.reset(np.random.default_rng(2))
    for _ in range(100):
        d = det.detect(Frame(IMAGE, BOX, 1.0))
        assert d.detected
        np.testing.assert_array_equal(d.box_xyxy, BOX)


def test_first_frame_rule_detects_even_when_occluded():
    det = SimulatedDetector()
    rng = np.random.default_rng(3)
    firsts, seconds = [], []
    for _ in range(500):
        det.reset(rng)
        firsts.append(det.detect(Frame(IMAGE, BOX, 0.01)).detected)
        seconds.append(det.detect(Frame(IMAGE, BOX, 0.01)).detected)
    assert all(firsts)
    assert np.mean(seconds) < 0.2  # p(0.01) = 0.046


def test_out_of_view_is_never_detected():
    det = SimulatedDetector()
    det.reset(np.random.default_rng(4))
    assert not det.detect(Frame(IMAGE, None, 0.0)).detected


def test_same_seed_same_detections():
    def run(seed):
        det = SimulatedDetector()
        det.reset(np.random.default_rng(seed))
        return [(d.detected, None if d.box_xyxy is None else d.box_xyxy.tolist())
                for d in (det.detect(Frame(IMAGE, BOX, v)) for v in np.linspace(0, 1, 50))]

    assert run(7) == run(7)
    assert run(7) != run(8)


def test_params_json_round_trip(tmp_path):
    params = SimulatedDetectorParams(
        detection_probability=PiecewiseLinear((0.0, 0.1, 0.5, 1.0), (0.0, 0.3, 0.9, 0.99)),
        box_sigma_px=PiecewiseLinear((0.0, 1.0), (2.0, 0.2)),
        always_detect_first_frame=False,
        source="calibration test",
    )
    path = tmp_path / "sim.json"
    params.to_json(path)
    assert SimulatedDetectorParams.from_json(path) == params
    assert [p.name for p in tmp_path.iterdir()] == ["sim.json"]  # no temp file left behind


def test_bad_params_are_refused_with_a_message(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"detection_probability": {"v": [0, 1]}}))
    with pytest.raises(ValueError, match="not a simulated-detector calibration: missing key 'y'"):
        SimulatedDetectorParams.from_json(bad)
    with pytest.raises(FileNotFoundError, match="make detector"):
        SimulatedDetectorParams.from_json(tmp_path / "missing.json")
    with pytest.raises(ValueError, match="probabilities must lie in"):
        SimulatedDetectorParams(detection_probability=PiecewiseLinear((0.0, 1.0), (0.0, 1.5)))
    with pytest.raises(ValueError, match="strictly increasing"):
        PiecewiseLinear((0.5, 0.2), (0.0, 1.0))
