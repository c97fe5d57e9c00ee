"""The variants: which share their first stages, and that every stage a grid variant trains is read."""

from control.experiments.figures import FIG2
from control.experiments.variants import EVALUATED, GRID, VARIANTS, shared_stages


def test_variants_share_the_stages_before_the_first_that_differs_and_only_with_the_same_architecture():
    assert shared_stages("cam-active-abstr-vis", "cam-active-abstr") == 2  # the reward is the distractors'
    assert shared_stages("cam-active-abstr", "cam-active-abstr-vis") == 2
    assert shared_stages("cam-active-abstr-randpre", "cam-active-abstr") == 0  # another first stage
    assert shared_stages("cam-active-abstr-nopretrain", "cam-active-abstr") == 0
    assert shared_stages("cam-active-full", "cam-active-abstr") == 0  # another architecture
    assert shared_stages("cam-random", "cam-static") == 0
    assert shared_stages("cam-active-abstr", "cam-active-abstr") == 0
    # the camera's price is in every stage's learner (Stage.ddpg), the static-camera one's too: nothing shared
    assert shared_stages("cam-active-abstr-camera-l2", "cam-active-abstr") == 0


def test_every_stage_a_grid_variant_trains_is_read_by_table_1_fig_2_or_a_claim():
    """A grid cell's last stage is what something reads: the real-detector evaluation (Table 1 and the
    claims on it) or a curve of Fig. 2; a stage after the last one read would be hours of training for
    nothing (the paper trains cam-static-absolute / cam-static-image without distractors only, Fig. 2a)."""
    drawn = {(variant, stage) for entries in FIG2.values() for _, variant, stages in entries for stage in stages}
    for variant in GRID:
        last = VARIANTS[variant][1][-1].name
        assert variant in EVALUATED or (variant, last) in drawn, (variant, last)
    assert VARIANTS["cam-static-absolute"][1] == VARIANTS["cam-static"][1][:1]
