# Two commands for a fresh machine (README): `make demo` and `make test`.
# Each creates .venv when it is missing and installs the pinned requirements.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
PY     := $(VENV)/bin/python
OUT    := out

.PHONY: demo test test-core test-numpy2 test-blender addon weights benchmarks clean

$(VENV)/.runtime: requirements.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip==24.3.1
	$(PY) -m pip install -q -r requirements.txt
	touch $@

# numpy 2 beside Blender's 1.26: the tests of core that need neither torch, librosa nor bpy
NP2    := .venv-np2
NP2_TESTS := tests/test_synth.py tests/test_readers.py tests/test_weights.py tests/test_quat.py \
	tests/test_hostile_inputs.py tests/test_beatpick.py tests/test_skeleton_features.py tests/test_bonemap.py tests/test_core_imports.py

$(NP2)/.ok: requirements-numpy2.txt
	test -x $(NP2)/bin/python || $(PYTHON) -m venv $(NP2)
	$(NP2)/bin/python -m pip install -q -r requirements-numpy2.txt
	touch $@

$(VENV)/.train: requirements-train.txt $(VENV)/.runtime
	$(PY) -m pip install -q -r requirements-train.txt
	touch $@

# A dance from the bundled example song, rendered headless: out/demo.mp4, out/demo.blend, out/demo.bvh
demo: $(VENV)/.runtime
	mkdir -p $(OUT)
	$(PY) run_blender_job.py generate --audio examples/example_song.wav --style waltz --seed 3 \
		--render $(OUT)/demo.mp4 --resolution 480x270 --save $(OUT)/demo.blend --out $(OUT)/demo.bvh

test: $(VENV)/.train $(NP2)/.ok
	$(PY) -m pytest tests/ -q -rs
	$(NP2)/bin/python -m pytest $(NP2_TESTS) -q -rs -W error::DeprecationWarning
	$(PY) blender_tests/run.py -q -rs

test-core: $(VENV)/.train
	$(PY) -m pytest tests/ -q -rs

test-numpy2: $(NP2)/.ok
	$(NP2)/bin/python -m pytest $(NP2_TESTS) -q -rs -W error::DeprecationWarning

test-blender: $(VENV)/.runtime
	$(PY) blender_tests/run.py -q -rs

addon: $(VENV)/.runtime
	$(PY) build_addon.py

# Rebuild the bundled weights from ../shared/data (about 140 minutes on 2 cores): train the base model
# (training/config.py preset cpu), export it, fine-tune it for melody control (the shipped recipe is
# finetune_control.py's defaults: 249 iterations, lr 3e-5, melody weight 1.0), export that, fine-tune
# salsa's own control columns against its data's kinetics (SALSA_STAGE, 15 min; the other styles stay
# as they are), and write each style's stage radius, jitter share, screened seed clips, pin strength,
# keep-moving level and re-read temperature into it (training/calibrate.py, about 30 min).
SALSA_STAGE = --styles salsa --style-columns-only --kinetic-weight 1 --random-share 0.5 --lr 1e-3 --max-iterations 250

weights: $(VENV)/.train
	$(PY) training/train.py --preset cpu --run-dir runs/base
	$(PY) training/export.py runs/base/last.pt --out runs/base.npz
	$(PY) training/finetune_control.py --weights runs/base.npz --run-dir runs/ft
	$(PY) training/finetune_control.py --weights runs/base.npz --run-dir runs/ft --export runs/ft.npz
	$(PY) training/finetune_control.py --weights runs/ft.npz --run-dir runs/ft_salsa $(SALSA_STAGE)
	$(PY) training/finetune_control.py --weights runs/ft.npz --run-dir runs/ft_salsa --export dance_synth_addon/weights/tclstm.npz
	$(PY) training/calibrate.py dance_synth_addon/weights/tclstm.npz

benchmarks: $(VENV)/.train
	$(PY) benchmarks/inference.py
	$(PY) benchmarks/bake.py
	$(PY) benchmarks/retarget.py
	$(PY) benchmarks/retarget_rigs.py
	$(PY) benchmarks/hostile_inputs.py
	$(PY) benchmarks/control.py
	$(PY) benchmarks/beats.py --seeds 24  # needs ../shared/data; writes benchmarks/RESULTS_beats.md
	$(PY) benchmarks/quality.py     # needs ../shared/data; writes benchmarks/RESULTS.md, per-style section included
	$(PY) benchmarks/seams.py       # needs ../shared/data; writes benchmarks/RESULTS_seams.md (64 takes per style and mode), docs/clean_start.png

clean:
	rm -rf $(OUT) dist .pytest_cache
