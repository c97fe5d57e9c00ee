# Entry points. Every target sets the project up first (once) when needed.
# PRESET=smoke|cpu|paper, SEED=, VARIANT= (one run), VARIANTS= and SEEDS= (grids and evaluation),
# DEVICE=auto|cpu|cuda (detector, RL updates, evaluation; auto: CUDA when torch sees a GPU).
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.setup-done
SEED   ?= 0
PRESET ?= cpu
ARGS   ?=
DEVICE ?= auto
OUT    ?= artifacts

VARIANT ?= cam-active-abstr
RESUME ?=
VARIANTS ?= $(VARIANT)
SEEDS  ?= $(SEED)

.PHONY: lock setup test test-slow docs demo show-preset pipeline smoke paper eval-real-detector dataset detector rl bench-env bench-dataset bench-detector bench-detector-train bench-detector-schedule bench-rl bench-replay bench-collect bench-devices bench-allocator clean

$(STAMP): pyproject.toml scripts/setup.sh constraints.txt
	bash scripts/setup.sh

## setup: Debian GL packages (if missing, as root), .venv, project + test extras, render self-test
setup:
	bash scripts/setup.sh

## lock: rewrite constraints.txt with the exact versions installed in .venv (after changing dependencies)
lock: $(STAMP)
	{ sed -n 1,2p constraints.txt; $(PY) -m pip freeze --exclude-editable | grep -v -i "^pyflakes=="; } > constraints.txt.new
	mv constraints.txt.new constraints.txt
	@echo "constraints.txt: $$(grep -vc '^#' constraints.txt) pinned packages; commit it"

## test: the fast test suite (3-9 min on 2 cores)
test: $(STAMP)
	$(PY) -m pytest -q -m "not slow"

## docs: docs/results.md, docs/benchmarks.md and README's result tables from the files under results/
docs: $(STAMP)
	$(PY) -m pipelines.docs

## test-slow: the long checks only (the learner's it-learns check, the rl and detector smoke chains; CI runs them)
test-slow: $(STAMP)
	$(PY) -m pytest -q -m slow

## demo: contact sheet of sample scenes + occlusion/lifting statistics at the start camera
demo: $(STAMP)
	$(PY) -m pipelines.scene_demo --seed $(SEED) --out $(OUT)/demo/scenes.png --stats $(OUT)/demo/scene_stats.json
	@echo "open $(OUT)/demo/scenes.png"

## show-preset: every number of PRESET's stages, one `section.field = value` a line (ARGS="--set ..." shows overrides)
show-preset: $(STAMP)
	$(PY) -m pipelines.show_preset --preset $(PRESET) $(ARGS)

## pipeline: the whole chain for VARIANT, SEED: dataset -> detector -> rl -> eval-real-detector (+ Table 1, Fig. 2)
pipeline: $(STAMP)
	$(PY) -m pipelines.pipeline --preset $(PRESET) --variant $(VARIANT) --seed $(SEED) --device $(DEVICE) $(ARGS)

## smoke: the whole chain at the smoke preset from nothing, then a check of every stage's products (CI)
smoke: $(STAMP)
	$(PY) -m pipelines.pipeline --preset smoke --variant $(VARIANT) --seed $(SEED) --check

## paper: every variant x seeds through its curriculum, evaluated, aggregated (default: the full grid, 5 seeds)
paper: $(STAMP)
	$(PY) -m pipelines.paper --preset $(PRESET) $(if $(filter command line,$(origin VARIANTS)),--variants $(VARIANTS)) $(if $(filter command line,$(origin SEEDS)),--seeds $(SEEDS)) --device $(DEVICE) $(ARGS)

## eval-real-detector: VARIANTS x SEEDS policies with the real detector (and the simulated ones) in distractor scenes
eval-real-detector: $(STAMP)
	$(PY) -m pipelines.eval_real_detector --preset $(PRESET) --variants $(VARIANTS) --seeds $(SEEDS) --device $(DEVICE) $(ARGS)

## dataset: render the detector's amodal COCO dataset -> artifacts/$(PRESET)/dataset (resumes if interrupted)
dataset: $(STAMP)
	$(PY) -m pipelines.dataset --preset $(PRESET) --seed $(SEED) $(ARGS)

## detector: train + evaluate the Faster R-CNN, calibrate the simulated detector -> artifacts/$(PRESET)/detector
##           (resumes from last.pt; ARGS="--weights FILE" initialises from local COCO/ImageNet weights)
detector: $(STAMP)
	$(PY) -m pipelines.detector --preset $(PRESET) --seed $(SEED) --device $(DEVICE) $(ARGS)

## rl: DDPG + HER for VARIANT through its curriculum -> artifacts/$(PRESET)/rl/$(VARIANT)/seed$(SEED)/<stage>
##     (rerun resumes; RESUME=<stage folder> continues that run)
rl: $(STAMP)
	$(PY) -m pipelines.rl --preset $(PRESET) --seed $(SEED) --variant $(VARIANT) $(if $(RESUME),--resume $(RESUME)) --device $(DEVICE) $(ARGS)

bench-rl: $(STAMP)
	$(PY) benchmarks/rl_updates.py

## bench-collect: env steps/s collecting with the policy in the loop, the lockstep AsyncVectorEnv loop vs episode workers
bench-collect: $(STAMP)
	$(PY) benchmarks/collection.py $(ARGS)

## bench-allocator: RL update and detector training step with glibc's allocator defaults vs freed memory kept
bench-allocator: $(STAMP)
	$(PY) benchmarks/allocator.py $(ARGS)

## bench-devices: detector training step and RL update, CPU vs CUDA side by side (CPU rows only without a GPU)
bench-devices: $(STAMP)
	$(PY) benchmarks/devices.py $(ARGS)

## bench-replay: seconds and bytes per checkpoint of the replay, whole replay.pt vs chunks (ARGS=--full: cpu size)
bench-replay: $(STAMP)
	$(PY) benchmarks/replay_checkpoint.py $(ARGS)

## bench-dataset / bench-detector: images/s of dataset rendering; detector ms/image (cpu vs paper model)
bench-dataset: $(STAMP)
	$(PY) benchmarks/dataset_images.py

bench-detector: $(STAMP)
	$(PY) benchmarks/detector_inference.py $(ARGS)

## bench-detector-train: s per training step of the cpu preset's model at FPN widths 256 / 128 / 64, side by side
bench-detector-train: $(STAMP)
	$(PY) benchmarks/detector_training.py $(ARGS)

## bench-detector-schedule: AP50 and detection rate against iterations, the snapshots of a run trained with
## ARGS="--snapshot-every 250" (make detector) and its last.pt (ARGS="--run artifacts/cpu/detector")
bench-detector-schedule: $(STAMP)
	$(PY) benchmarks/detector_schedule.py $(ARGS)

## bench-env: env steps/s (full step) vs physics alone, one core
bench-env: $(STAMP)
	$(PY) benchmarks/env_steps.py

clean:
	rm -rf $(OUT) .pytest_cache
