# Two commands for a fresh machine (README): `make demo` and `make test`.
# Each creates .venv when it is missing and installs the pinned requirements.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
PY     := $(VENV)/bin/python
OUT    := out

.PHONY: demo test test-core test-blender addon benchmarks clean

$(VENV)/.runtime: requirements.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip==24.3.1
	$(PY) -m pip install -q -r requirements.txt
	touch $@

$(VENV)/.train: requirements-train.txt $(VENV)/.runtime
	$(PY) -m pip install -q -r requirements-train.txt
	touch $@

# A dance from the bundled example song, rendered headless: out/demo.mp4, out/demo.blend, out/demo.bvh
demo: $(VENV)/.runtime
	mkdir -p $(OUT)
	$(PY) run_blender_job.py generate --audio examples/example_song.wav --style waltz --seed 3 \
		--render $(OUT)/demo.mp4 --resolution 640x360 --save $(OUT)/demo.blend --out $(OUT)/demo.bvh

test: $(VENV)/.train
	$(PY) -m pytest tests/ -q -rs
	$(PY) blender_tests/run.py -q -rs

test-core: $(VENV)/.train
	$(PY) -m pytest tests/ -q -rs

test-blender: $(VENV)/.runtime
	$(PY) blender_tests/run.py -q -rs

addon: $(VENV)/.runtime
	$(PY) build_addon.py

benchmarks: $(VENV)/.train
	$(PY) benchmarks/inference.py
	$(PY) benchmarks/bake.py
	$(PY) benchmarks/retarget.py
	$(PY) benchmarks/control.py
	$(PY) benchmarks/quality.py     # needs ../shared/data; writes benchmarks/RESULTS.md

clean:
	rm -rf $(OUT) dist .pytest_cache
