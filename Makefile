# One-command set-up and runs. Every target installs what it needs first (idempotent).
#   make case CASE=gs094 [SET="key=value ..."]   run cases/<CASE>.toml -> results/<CASE>/
#   make case CASE=gs094 RESUME=1                 continue its interrupted or killed run from the last checkpoint
#   make test                                     the test suite (what CI runs)
#   make bench                                    speed benchmarks -> results/bench/
#   make sweep CASE=fig8 OVER="key=v1,v2 ..." [SET=...] [WORKERS=n] [SCHEDULER=tcp://host:port]
#                                                 a sweep on Dask -> results/<CASE>/sweep/ (docs/sweeps.md)
#   make fig4                                     Fig. 4: K Ss^2 against gs with Carman-Kozeny
#   make fig8                                     Fig. 8: sigma_max against gs (coupled runs, minutes)
#   make compare CASE=gs094                       partitioned against the monolithic reference -> results/<CASE>/compare/
#   make compare CASE=gs094 AGAINST="k=v ..."     the case against itself with those overrides (the reference)
#   make cooling CASE=gs094_cooling               a tensile test while cooling against its isothermal twin -> results/<CASE>/cooling/
#   make accuracy CASE=gs094 [SET=...] [KNOBS="key ..."] [WORKERS=n]
#                                                 each knob of accuracy.knobs alone, errors and Pareto figures -> results/<CASE>/accuracy/
#   PRESET=quick|paper|reference                  with case, check, sweep, compare, accuracy: cases/presets/<PRESET>.toml over the case
#   make mutate                                   mutation testing of the physics modules -> results/mutate/ (not CI)
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
# libglu1-mesa ... libxinerama1: the libraries the gmsh wheel links (yade pulls them in too)
DEBS := yade freefem++ libfreefem++ libglu1-mesa libxcursor1 libxft2 libxinerama1
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
CASE ?= smoke
SET ?=
OVER ?=
PRESET ?=
KNOBS ?=
# PRESET=name is scene.preset=name, validated with the case (cases/presets/<name>.toml)
SET_P = $(strip $(SET) $(if $(strip $(PRESET)),scene.preset=$(PRESET)))
SWEEP_SET = $(strip $(SET_P) $(if $(strip $(WORKERS)),sweep.workers=$(WORKERS)) $(if $(strip $(SCHEDULER)),sweep.scheduler=\"$(SCHEDULER)\"))
RESUME ?=

.PHONY: setup system venv case check test test-slow bench sweep fig4 fig8 compare cooling accuracy mutate clean

setup: system venv

system:
	@missing=""; for p in $(DEBS); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages:$$missing"; \
	  $(SUDO) apt-get update -qq && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq $$missing >/dev/null; \
	fi

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $@

venv: $(VENV)/.installed

case: setup
	$(PY) -m workflow run $(CASE) $(if $(SET_P),--set $(SET_P)) $(if $(filter 1,$(RESUME)),--resume)

check: venv
	$(PY) -m workflow check $(CASE) $(if $(SET_P),--set $(SET_P))

test: setup
	$(PY) -m pytest -q

test-slow: setup
	$(PY) -m pytest -q -m slow

bench: setup
	$(PY) -m benchmarks $(BENCH)

sweep: setup
	$(PY) -m workflow sweep $(CASE) $(if $(strip $(OVER)),--over $(OVER)) $(if $(SWEEP_SET),--set $(SWEEP_SET))

fig4 fig8: setup
	$(PY) -m workflow sweep $@ $(if $(strip $(OVER)),--over $(OVER)) $(if $(SWEEP_SET),--set $(SWEEP_SET))

compare: setup
	$(PY) -m workflow compare $(CASE) $(if $(SET_P),--set $(SET_P)) $(if $(AGAINST),--against $(AGAINST))

cooling: setup
	$(PY) -m workflow cooling $(CASE) $(if $(SET_P),--set $(SET_P))

accuracy: setup
	$(PY) -m workflow accuracy $(CASE) $(if $(SWEEP_SET),--set $(SWEEP_SET)) $(if $(strip $(KNOBS)),--knobs $(KNOBS))

$(VENV)/.mutate: pyproject.toml | $(VENV)/.installed
	$(PY) -m pip install -q -e '.[test,mutate]'
	touch $@

mutate: setup $(VENV)/.mutate
	$(PY) tools/mutate.py

clean:
	rm -rf results .pytest_cache
