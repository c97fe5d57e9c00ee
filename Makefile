# Entry points. Every target sets the project up first (once) when needed.
# PRESET=smoke|cpu|paper and SEED= will apply to the training stages as they land.
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.setup-done
SEED   ?= 0
OUT    ?= artifacts

.PHONY: setup test test-slow demo bench-env clean

$(STAMP): pyproject.toml scripts/setup.sh
	bash scripts/setup.sh

## setup: Debian GL packages (if missing, as root), .venv, project + test extras, render self-test
setup:
	bash scripts/setup.sh

## test: the fast test suite (a minute or two on 2 cores)
test: $(STAMP)
	$(PY) -m pytest -q -m "not slow"

## test-slow: the long checks only
test-slow: $(STAMP)
	$(PY) -m pytest -q -m slow

## demo: contact sheet of sample scenes + occlusion/lifting statistics at the start camera
demo: $(STAMP)
	$(PY) -m pipelines.scene_demo --seed $(SEED) --out $(OUT)/demo/scenes.png --stats $(OUT)/demo/scene_stats.json
	@echo "open $(OUT)/demo/scenes.png"

## bench-env: env steps/s (full step) vs physics alone, one core
bench-env: $(STAMP)
	$(PY) benchmarks/env_steps.py

clean:
	rm -rf $(OUT) .pytest_cache
