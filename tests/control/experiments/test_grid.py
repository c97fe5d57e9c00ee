"""The grid engine: every cell runs, what a retry can mend is retried, failures are named after the others
finished; the Ray engine runs the smoke grid on a local 2-CPU Ray (slow); grid.json keeps each cell's times and
grid_time.md sizes the grid for N cores from them."""

import json
import os

import pytest

from control.experiments.grid import Cell, GridError, grid_time_markdown, makespan, record_cell, run_cells


def _flaky_cells(tmp_path):
    """A cell function: seed 1 hits an OSError on its first try, seed 2 a user's error every time."""

    def train(variant, seed):
        marker = tmp_path / f"{variant}-{seed}.tried"
        tries = int(marker.read_text()) + 1 if marker.exists() else 1
        marker.write_text(str(tries))
        if seed == 1 and tries == 1:
            raise OSError("disk went away")
        if seed == 2:
            raise ValueError("bad setting")
        return {"variant": variant, "seed": seed}

    return train


def test_local_engine_retries_what_a_retry_mends_and_names_the_cells_that_failed(tmp_path):
    cells = [Cell("v", s) for s in (0, 1, 2, 3)]
    lines = []
    with pytest.raises(GridError) as e:
        run_cells(cells, _flaky_cells(tmp_path), engine="local", retries=1, log=lines.append)
    assert e.value.failed == {Cell("v", 2): "ValueError: bad setting"}
    assert "1 of 4 cells failed" in str(e.value) and "v/seed2" in str(e.value)
    tries = {s: int((tmp_path / f"v-{s}.tried").read_text()) for s in (0, 1, 2, 3)}
    assert tries == {0: 1, 1: 2, 2: 1, 3: 1}  # the OSError retried once, the user's error not, seed 3 still ran
    assert any("v/seed1: try 1 failed (OSError: disk went away); retrying" in line for line in lines)


def test_local_engine_without_retries_fails_a_cell_at_its_first_error(tmp_path):
    with pytest.raises(GridError) as e:
        run_cells([Cell("v", 1)], _flaky_cells(tmp_path), engine="local", retries=0, log=lambda _: None)
    assert e.value.failed == {Cell("v", 1): "OSError: disk went away"}
    done = run_cells([Cell("v", 1)], _flaky_cells(tmp_path), engine="local", retries=0, log=lambda _: None)
    assert done[Cell("v", 1)]["result"] == {"variant": "v", "seed": 1}


def test_each_finished_cell_is_handed_over_before_the_next_one_trains(tmp_path):
    events = []

    def train(variant, seed):
        events.append(f"train {seed}")
        if seed == 1:
            raise ValueError("bad setting")
        return seed

    with pytest.raises(GridError):
        run_cells([Cell("v", s) for s in (0, 1, 2)], train, engine="local", retries=0, log=lambda _: None,
                  on_done=lambda cell, entry: events.append(f"done {cell.seed} -> {entry['result']}"))
    assert events == ["train 0", "done 0 -> 0", "train 1", "train 2", "done 2 -> 2"]  # a failed cell is not handed over


def test_each_finished_cell_names_the_machine_it_ran_on(tmp_path):
    done = run_cells([Cell("v", 0)], lambda v, s: s, engine="local", retries=0, log=lambda _: None)
    where = done[Cell("v", 0)]["machine"]
    assert where["cpus"] == os.cpu_count() and where["cpu"]  # grid.json's minutes say which machine made them
    assert set(where) == {"cpu", "cache", "cpus", "gpu", "simd"}
    assert where["simd"] is None or set(where["simd"]) <= {"avx2", "avx512f", "avx512_bf16", "amx_bf16"}
    record_cell(tmp_path / "grid.json", Cell("v", 0), {**done[Cell("v", 0)], "result": []}, "local", 2)
    assert json.loads((tmp_path / "grid.json").read_text())["cells"][0]["machine"] == where


def test_makespan_puts_each_cell_on_the_first_free_slot_longest_first():
    assert makespan([3.0, 1.0, 2.0], 1) == 6.0  # one at a time: the sum
    assert makespan([3.0, 1.0, 2.0], 5) == 3.0  # more slots than cells: the longest
    assert makespan([4.0, 3.0, 3.0], 2) == 6.0  # 4 | 3 + 3
    assert makespan([3.0, 3.0, 2.0, 2.0, 2.0], 2) == 7.0  # longest first: 3 + 2 + 2 | 3 + 2
    with pytest.raises(ValueError, match="slots must be >= 1"):
        makespan([1.0], 0)


def test_bad_engine_or_retries_are_refused():
    with pytest.raises(ValueError, match="engine must be one of"):
        run_cells([Cell("v", 0)], lambda v, s: None, engine="slurm")
    with pytest.raises(ValueError, match="retries must be >= 0"):
        run_cells([Cell("v", 0)], lambda v, s: None, engine="local", retries=-1)


def test_a_cell_put_back_from_an_export_keeps_the_time_and_date_of_the_run_that_trained_it(tmp_path):
    """Naming a finished cell again in a later piece of the grid (a new checkout restoring it) trains nothing:
    its grid.json entry must stay the training run's, not become the restore's few seconds and the restore's date."""
    grid, cell = tmp_path / "grid.json", Cell("cam-static", 0)
    trained = [{"stage": "static-nodistr", "epochs": 2, "env_steps": 200, "wall_s": 1000.0, "dir": "x"},
               {"stage": "distractors", "epochs": 2, "env_steps": 200, "wall_s": 2000.0, "dir": "y"}]
    record_cell(grid, cell, {"wall_s": 3010.0, "result": trained}, "local", 2)
    first = json.loads(grid.read_text())["cells"][0]
    put_back = [{**st, "restored": True} for st in trained]
    record_cell(grid, cell, {"wall_s": 7.0, "result": put_back}, "local", 2)
    assert json.loads(grid.read_text())["cells"] == [first]
    record_cell(tmp_path / "new.json", cell, {"wall_s": 7.0, "result": put_back}, "local", 2)
    assert json.loads((tmp_path / "new.json").read_text())["cells"][0]["stages_wall_s"] == 3000.0  # lacked it: added
    resumed = [put_back[0], {**trained[1], "wall_s": 2500.0}]  # a stage trained here: the new entry replaces it
    record_cell(grid, cell, {"wall_s": 600.0, "result": resumed}, "local", 2)
    assert json.loads(grid.read_text())["cells"][0]["wall_s"] == 600.0


def test_a_cell_named_again_after_it_finished_in_this_checkout_keeps_the_entry_of_the_run_that_trained_it(tmp_path):
    """`make paper --seeds 2 3` after seed 2 trained: seed 2's stages had finished (train_curriculum marks them
    finished_before) and its entry stays the training run's, not the rerun's seconds and date."""
    grid, cell = tmp_path / "grid.json", Cell("cam-active-abstr", 2)
    trained = [{"stage": "static-nodistr", "epochs": 12, "env_steps": 4000, "wall_s": 600.0, "dir": "x"}]
    record_cell(grid, cell, {"wall_s": 610.0, "result": trained}, "local", 2)
    first = json.loads(grid.read_text())["cells"][0]
    record_cell(grid, cell, {"wall_s": 8.7, "result": [{**trained[0], "finished_before": True}]}, "local", 2)
    assert json.loads(grid.read_text())["cells"] == [first]


def test_a_tagged_run_of_a_variant_and_seed_keeps_its_own_entry_beside_the_untagged_one(tmp_path):
    """A study's `--tag` run of cam-active-abstr seed 2 in the grid's root must not replace the grid's own seed 2."""
    grid, cell = tmp_path / "grid.json", Cell("cam-active-abstr", 2)
    stage = {"stage": "static-nodistr", "epochs": 12, "env_steps": 4000, "dir": "x"}
    record_cell(grid, cell, {"wall_s": 610.0, "result": [{**stage, "wall_s": 600.0}]}, "local", 2)
    record_cell(grid, cell, {"wall_s": 410.0, "result": [{**stage, "wall_s": 400.0}]}, "local", 2, tag="study")
    cells = json.loads(grid.read_text())["cells"]
    assert [(c.get("tag", ""), c["stages_wall_s"]) for c in cells] == [("", 600.0), ("study", 400.0)]
    # the tagged one trained again replaces only its own entry
    record_cell(grid, cell, {"wall_s": 510.0, "result": [{**stage, "wall_s": 500.0}]}, "local", 2, tag="study")
    cells = json.loads(grid.read_text())["cells"]
    assert [(c.get("tag", ""), c["stages_wall_s"]) for c in cells] == [("", 600.0), ("study", 500.0)]


def test_grid_time_sums_each_machine_and_sizes_the_grid_for_n_cores_from_the_measured_cells():
    fast = {"cpu": "Xeon", "cache": "480 MB", "cpus": 2, "gpu": None}
    st = lambda name, s, **kw: {"stage": name, "wall_s": s, **kw}  # noqa: E731
    cells = [{"variant": "cam-active-abstr", "seed": 0, "stages_wall_s": 3600.0, "machine": fast,
              "stages": [st("static-nodistr", 2400.0), st("distractors", 1200.0)]},
             {"variant": "cam-active-abstr-vis", "seed": 0, "stages_wall_s": 1800.0, "machine": fast,
              "stages": [st("static-nodistr", 2400.0, restored=True, trained_by="cam-active-abstr"),
                         st("distractors", 1800.0)]},
             {"variant": "cam-static", "seed": 0, "stages_wall_s": 7200.0,
              "stages": [st("static-nodistr", 7200.0)]}]
    bf16 = {**fast, "simd": ["avx2", "avx512f", "avx512_bf16"]}  # the same model and cache, bf16 kernels
    cells.append({"variant": "cam-random", "seed": 0, "stages_wall_s": 360.0, "machine": bf16,
                  "stages": [st("static-nodistr", 360.0)]})
    text = grid_time_markdown({"cells": cells}, cpus_per_cell=2, cores=(2, 4, 8))
    assert "| Xeon, cache 480 MB, 2 CPUs | 2 | 1.5 |" in text  # the lender's stage counts in its own cell only
    assert "| Xeon, cache 480 MB, AVX-512 BF16, 2 CPUs | 1 | 0.1 |" in text  # another machine for the table
    assert "| not recorded (an entry from before grid.json named machines) | 1 | 2.0 |" in text
    assert "| all | 4 | 3.6 |" in text
    assert "| 2 | 1 | 3.6 |" in text  # one at a time: the vis cell takes its pretraining from its lender
    assert "| 4 | 2 | 2.2 |" in text  # 2 h | 1.17 h (vis, training its own pretraining) + 1 h + 0.1 h
    assert "| 8 | 4 | 2.0 |" in text  # the longest cell



@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.mark.slow
def test_ray_engine_retries_and_names_failures_like_the_local_one(tmp_path, local_ray):
    cells = [Cell("v", s) for s in (0, 1, 2)]
    with pytest.raises(GridError) as e:
        run_cells(cells, _flaky_cells(tmp_path), engine="ray", cpus_per_cell=1, retries=1, log=lambda _: None)
    assert e.value.failed == {Cell("v", 2): "ValueError: bad setting"}
    assert int((tmp_path / "v-1.tried").read_text()) == 2 and int((tmp_path / "v-2.tried").read_text()) == 1
    with pytest.raises(ValueError, match="reserves 4 CPUs but the Ray cluster has 2"):
        run_cells(cells, _flaky_cells(tmp_path), engine="ray", cpus_per_cell=4, log=lambda _: None)


@pytest.mark.slow
def test_the_smoke_grid_trains_through_a_local_2_cpu_ray(tmp_path, local_ray):
    from control.experiments.paper import run_paper

    out = run_paper("smoke", tmp_path, ["cam-static"], [0, 1], evaluate=False, engine="ray", cpus_per_cell=1,
                    log=lambda _: None, export=tmp_path / "export")
    for seed in (0, 1):
        for st in ("static-nodistr", "distractors"):
            rows = (tmp_path / f"rl/cam-static/seed{seed}/{st}/progress.csv").read_text().splitlines()
            assert len(rows) == 2  # header + the smoke preset's one epoch
    record = json.loads((out / "grid.json").read_text())
    assert sorted(c["seed"] for c in record["cells"]) == [0, 1] and all(c["engine"] == "ray" for c in record["cells"])
    assert all(c["machine"]["cpus"] == os.cpu_count() for c in record["cells"])  # measured in the task, on its node
    assert "| 2 | 2 |" in (out / "grid_time.md").read_text()  # 1 CPU per cell: 2 cells at once on 2 cores
    assert all((tmp_path / f"export/rl/cam-static/seed{s}/policy.pt").exists() for s in (0, 1))
    assert all(c["stages"][-1]["stage"] == "distractors" for c in record["cells"])
    assert (out / "fig2.png").exists()
