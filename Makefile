# Two commands do all the set-up: `make run` (the live node plus recorder on the default
# scene) and `make test`. With a sourced ROS 2 Jazzy (ROS_DISTRO=jazzy) the project
# virtualenv sees the system's ROS packages and only adds the pinned non-ROS wheels;
# without one it also installs ROS 2 Jazzy's Python wheels (.ci/requirements-ros.txt).
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
# Localhost-only DDS with a project-specific domain unless the caller chose one.
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export ROS_DOMAIN_ID ?= 57
export PYTHONDONTWRITEBYTECODE := 1

ifeq ($(ROS_DISTRO),jazzy)
REQS := .ci/requirements.txt
VENV_FLAGS := --system-site-packages
else
REQS := .ci/requirements.txt .ci/requirements-ros.txt
VENV_FLAGS :=
endif
STAMP := $(VENV)/.installed-$(shell cat $(REQS) setup.py setup.cfg | sha1sum | cut -c1-12)

.PHONY: venv test test-fast run bench bench-peers performance tradeoff atlas convergence pictures fade-pictures day-pictures fig9 clean

# A rerun reuses the virtualenv; it is rebuilt only when the pins or the package's set-up
# (setup.py, setup.cfg: its console scripts) change.
$(STAMP): $(REQS) setup.py setup.cfg
	@test -x $(PY) || $(PYTHON) -m venv $(VENV_FLAGS) $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check $(addprefix -r ,$(REQS))
	@# The working tree itself, installed editable (PEP 660, with the pinned wheel and no
	@# download): code edits need no reinstall, and setup.py's console scripts asagao_sim,
	@# asagao_recorder, asagao_render land in $(VENV)/bin. --use-pep517 because the legacy
	@# `setup.py develop` would put them where setup.cfg sends colcon's (lib/asagao_ros).
	$(PY) -m pip install -q --disable-pip-version-check --no-deps --no-build-isolation --use-pep517 -e .
	@# The .pth file of earlier set-ups is replaced by the editable install.
	rm -f "$$($(PY) -c 'import site; print(site.getsitepackages()[0])')/asagao_ros-src.pth"
	rm -f $(VENV)/.installed-* && touch $@

# Numba compiles each kernel on its first call (minutes here); warming compiles all of them
# once into the on-disk cache and caches the default scene's bloom, so the first start
# after set-up loads them in about a second. Redone after an edit to the core, whose
# cache is then dropped (asagao_ros/core/__init__.py). python -m asagao_ros.core.warmup
# warms by hand, e.g. for another NUMBA_CACHE_DIR.
WARM := $(VENV)/.numba-warm
WARM_SCENES := params/flower.yaml

$(WARM): $(STAMP) $(wildcard asagao_ros/core/*.py asagao_ros/core/*/*.py) $(WARM_SCENES)
	$(PY) -m asagao_ros.core.warmup --quiet $(addprefix --params-file ,$(WARM_SCENES))
	touch $@

# The viewers' schema parsers for test/test_viewer_parsers.py, pinned in its package-lock.json
# (Foxglove Studio 1.48's and Lichtblick's); reinstalled when the pins change.
NPM_DIR := test/viewer_parsers
NPM_FILES := $(NPM_DIR)/package.json $(NPM_DIR)/package-lock.json
NPM_STAMP := $(VENV)/.npm-$(shell cat $(NPM_FILES) | sha1sum | cut -c1-12)

$(NPM_STAMP): $(NPM_FILES) | $(STAMP)
	cd $(NPM_DIR) && npm ci --no-audit --no-fund
	rm -f $(VENV)/.npm-* && touch $@

venv: $(WARM) $(NPM_STAMP)

test: venv
	$(PY) -m pytest -q --durations=25 test

# The edit loop: every test but those marked slow (whole fades, subprocesses, sweeps).
test-fast: venv
	$(PY) -m pytest -q -m "not slow" --durations=10 test

# The scene of `make run` (params/day.yaml: the whole day from the bud).
PARAMS ?= params/flower.yaml

run: venv
	$(PY) -m asagao_ros.run_all --params-file $(PARAMS)

bench: venv
	$(PY) bench/fade.py --scene flower
	$(PY) bench/fade.py --scene pillar
	$(PY) bench/step_cost.py
	$(PY) bench/marker_wire.py
	$(PY) bench/startup.py
	$(PY) bench/render.py
	$(PY) bench/fig9.py
	$(PY) bench/tradeoff.py
	$(PY) bench/convergence.py
	$(PY) bench/live.py
	$(PY) bench/steering.py
	$(PY) bench/sweep_scaling.py
	$(PY) bench/day.py

# Today's figures (msg_docs/performance.md): a fade per preset, the first start after set-up,
# a short step, steering, the Marker encoding, medians and side-by-side ratios, the CPU named
# (about half an hour here; `python bench/performance.py --quick` in a minute or two).
performance: venv
	$(PY) bench/performance.py

# The speed/accuracy table and plot of the README (msg_docs/tradeoff.md, img/tradeoff.png).
tradeoff: venv
	$(PY) bench/tradeoff.py

# The README's pictures: the fade (bloom, mid-fade, end), the day, the paper's Fig. 9.
pictures: fade-pictures day-pictures fig9

fade-pictures: venv
	$(PY) -m asagao_ros.frames --params params/flower.yaml --output-dir msg_docs/img --hours 0,2.5,5

fig9: venv
	$(PY) bench/fig9.py

# The README's picture of the day (bud, opening, full bloom, mid-fade, end).
day-pictures: venv
	$(PY) -m asagao_ros.frames --params params/day.yaml --output-dir msg_docs/img/day --hours=-2,-1,0,2.5,5 --montage day.png

# The fading atlas (msg_docs/atlas.md, img/atlas-*.png): gamma_i x gamma_o at the rest
# state, the pillar on a 6 x 4 grid (one fade a cell: it has no natural variation), the
# flower on 3 x 2 with each cell over 8 seeds of its natural variation; one Dask worker
# per core, cached by content (a rerun computes only what changed).
atlas: venv
	nice -n 10 $(PY) -m asagao_ros.atlas --scene both --grid 6x4 --flower-grid 3x2 --seeds 8

# Per-seed convergence: how far a 10x tighter tolerance moves one seed's 5 h shape, over
# natural-variation amplitudes (the 2 % fades are the trade table's, from its cache).
convergence: venv
	$(PY) bench/convergence.py

# The core's short step against NumPy and Warp, and its IPC contact against IPC Toolkit
# (bench-only extras, pinned).
bench-peers: venv
	$(PY) -m pip install -q --disable-pip-version-check -r .ci/requirements-bench.txt
	$(PY) bench/peers.py
	$(PY) bench/contact_peers.py

clean:
	rm -rf $(VENV) build install log .pytest_cache
