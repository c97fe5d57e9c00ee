"""The run folders of a preset's artifacts and the simulated detector a run trains with."""

import pytest

from control.experiments.presets import PRESET_CONFIGS
from control.experiments.runs import last_stage_checkpoint, sim_detector_params, stage_dir
from tests.control.experiments.run_folders import calibration


def test_run_folders_are_preset_root_rl_variant_tag_seed_stage(tmp_path):
    assert stage_dir(tmp_path, "cam-static", 3, "distractors") == tmp_path / "rl/cam-static/seed3/distractors"
    assert stage_dir(tmp_path, "cam-static", 0, "distractors", "priv") == \
        tmp_path / "rl/cam-static+priv/seed0/distractors"
    assert last_stage_checkpoint(tmp_path, "cam-active-abstr", 1, "x") == \
        tmp_path / "rl/cam-active-abstr+x/seed1/distractors/checkpoint.pt"


def test_sim_detector_choices_resolve_to_the_paper_curve_the_calibration_or_a_file(tmp_path):
    from perception.detector import SimulatedDetectorParams

    assert sim_detector_params("paper", tmp_path)[0] == SimulatedDetectorParams()
    assert sim_detector_params("auto", tmp_path)[1]["choice"] == "paper"  # no detector run yet
    with pytest.raises(FileNotFoundError, match="make detector"):
        sim_detector_params("calibrated", tmp_path)
    params = calibration(tmp_path)
    for choice, name in (("calibrated", "calibrated"), ("auto", "calibrated"),
                         (str(tmp_path / "detector" / "calibration.json"), "file")):
        got, record = sim_detector_params(choice, tmp_path)
        assert got == params and record["choice"] == name and record["params"]["source"] == "test"
    assert PRESET_CONFIGS["paper"].sim_detector == "paper"
