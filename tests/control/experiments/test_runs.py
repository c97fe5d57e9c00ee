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


@pytest.mark.parametrize("content, what", [("hello, not JSON", "not JSON"), ("[1, 2]", "not a JSON object"),
                                           ('{"source": "x"}', "missing key"),
                                           ('{"detection_probability": {"v": [0, 1], "y": [0]}, '
                                            '"box_sigma_px": {"v": [0, 1], "y": [1, 0]}}', "wrong shape")])
def test_a_file_that_is_no_calibration_is_refused_naming_it_what_is_wrong_and_what_to_pass(tmp_path, content, what):
    from control.agents import AgentConfigError

    bad = tmp_path / "notes.json"
    bad.write_text(content)
    with pytest.raises(AgentConfigError) as e:
        sim_detector_params(str(bad), tmp_path)
    line = str(e.value)
    assert "\n" not in line and str(bad) in line and what in line, line
    assert "calibration.json written by `make detector`" in line and "paper|calibrated|auto" in line


def test_a_folder_given_as_the_calibration_is_refused_in_one_line(tmp_path):
    from control.agents import AgentConfigError

    with pytest.raises(AgentConfigError, match="not a readable file"):
        sim_detector_params(str(tmp_path), tmp_path)
