import json

import pytest

from pipelines import rl as stage


def test_unknown_variant_is_refused_with_the_choices(capsys):
    assert stage.main(["--variant", "cam-magic", "--preset", "smoke"]) == 2
    assert "unknown variant 'cam-magic'" in capsys.readouterr().err


def test_every_variant_builds_its_first_stage(tmp_path):
    for variant, (arch, stages) in stage.VARIANTS.items():
        trainer, record = stage.build_stage(variant, stages[0], stage.PRESET_CONFIGS["smoke"], 0, tmp_path / variant, {})
        assert record["agent"]["architecture"] == arch
        if variant == "cam-active-abstr":
            assert [s.name for s in stages] == ["static-nodistr", "active-nodistr", "distractors"]
            assert trainer.agent.camera_mode == "zero"  # static-camera pretraining of the active agent
        if variant == "cam-active-abstr-vis":
            assert stages[-1].env_kwargs["visibility_reward"] == 0.25


def test_paper_preset_is_the_original_schedule():
    p = stage.PRESET_CONFIGS["paper"]
    assert (p.loop.cycles_per_epoch, p.loop.episodes_per_cycle * 20, p.loop.updates_per_cycle) == (20, 800, 40)
    assert (p.her.strategy, p.her.k, p.ddpg.batch_size, p.ddpg.random_eps, p.ddpg.noise_std) == ("final", 1, 128, 0.2, 0.01)


@pytest.mark.slow
def test_smoke_chain_runs_and_a_checkpoint_of_another_architecture_is_refused(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(stage, "artifacts_dir", lambda preset: tmp_path / preset)
    assert stage.main(["--variant", "state", "--preset", "smoke"]) == 0
    ck = tmp_path / "smoke" / "rl" / "state" / "seed0" / "state" / "checkpoint.pt"
    assert ck.exists()
    assert stage.main(["--variant", "cam-static", "--preset", "smoke", "--init", str(ck)]) == 2
    assert "another agent" in capsys.readouterr().err
    assert stage.main(["--variant", "cam-static", "--preset", "smoke"]) == 0
    rows = (tmp_path / "smoke/rl/cam-static/seed0/distractors/progress.csv").read_text().splitlines()
    assert rows[0].startswith("epoch,env_steps,wall_s,eval_success_rate") and len(rows) == 2
    cfg = json.loads((tmp_path / "smoke/rl/cam-static/seed0/distractors/config.json").read_text())
    assert cfg["variant"] == "cam-static" and "git_sha" in cfg
