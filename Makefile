# Two commands on a fresh machine: `make demo` and `make test`.
# TORCH_SPEC is the CPU default; override it to keep a CUDA build, e.g. `make test TORCH_SPEC=torch`.
PYTHON ?= python3
VENV ?= .venv
TORCH_SPEC ?= torch==2.13.0
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast test-blender test-viewer bench clean-venv

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install --quiet --upgrade pip
	# torch first, pinned, so that no dependency resolution pulls a multi-GB CUDA build.
	$(PIP) install --quiet "$(TORCH_SPEC)"
	$(PIP) install --quiet -e ".[test]"
	touch $(STAMP)

# The main job on the embedded default (synthetic teacher, shipped student), seed 0.
demo: $(STAMP)
	$(VENV)/bin/panohair generate --seed 0 --out out/demo
	@echo "outputs in out/demo: head.ply, hair_surface.ply, hair_volume.ply (PLY), strands.usdc / .hair / .ply,"
	@echo "previews/*.png and report.json. Blender: File > Import > Universal Scene Description (strands.usdc)"
	@echo "and File > Import > Stanford PLY with Forward Z, Up Y, Scale 0.45 (meshes, lined up with the strands;"
	@echo "hair and orientation become attributes)."

test: $(STAMP)
	$(PY) -m pytest -q

# Blender as a Python module (~1 GB) in its own venv: it bundles its own pxr, which must not meet
# usd-core in .venv. The tests marked `blender` import our exports into it and render them (a
# Workbench PNG of the scene, a Cycles one of a wide strand).
BLENDER_VENV ?= .venv-blender
BPY_SPEC ?= bpy==5.0.1
BLENDER_STAMP := $(BLENDER_VENV)/.installed

$(BLENDER_STAMP):
	test -x $(BLENDER_VENV)/bin/python || $(PYTHON) -m venv $(BLENDER_VENV)
	$(BLENDER_VENV)/bin/python -m pip install --quiet --upgrade pip
	$(BLENDER_VENV)/bin/python -m pip install --quiet "$(BPY_SPEC)"
	touch $(BLENDER_STAMP)

test-blender: $(STAMP) $(BLENDER_STAMP)
	$(PY) -m pytest -q -m blender tests/blender

# Debian's chromium, headless with software WebGL, as the real client of `panohair view`: the tests
# marked `viewer` open the viewer in it and check what its canvas draws. apt-get needs root (CI runs
# as root); elsewhere it goes through sudo.
SUDO := $(shell [ "$$(id -u)" -eq 0 ] || echo sudo)

test-viewer: $(STAMP)
	command -v chromium >/dev/null || ($(SUDO) apt-get update -qq && \
		$(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium)
	$(PY) -m pytest -q -m viewer tests/viewer

test-fast: $(STAMP)
	$(PY) -m pytest -q -m "not slow"

# Quick versions of the benchmarks (minutes); the README gives the full-size commands.
bench: $(STAMP)
	$(PY) benchmarks/gabor.py
	$(PY) benchmarks/teacher_fidelity.py --seeds 1000-1002 --views 2
	$(PY) benchmarks/train_speed.py --steps 3
	$(PY) benchmarks/previews.py --repeat 1
	$(PY) benchmarks/surface_error.py

clean-venv:
	rm -rf $(VENV)
