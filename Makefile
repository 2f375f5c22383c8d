# One-command set-up and runs. Every target installs what it needs first (idempotent).
#   make case CASE=gs094 [SET="key=value ..."]   run cases/<CASE>.toml -> results/<CASE>/
#   make case CASE=gs094 RESUME=1                 continue its interrupted or killed run from the last checkpoint
#   make test                                     the test suite (what CI runs)
#   make bench                                    speed benchmarks -> results/bench/
#   make fig4                                     Fig. 4: K Ss^2 against gs with Carman-Kozeny
#   make fig8                                     Fig. 8: sigma_max against gs (coupled runs, minutes)
#   make compare CASE=gs094                       partitioned against the monolithic reference -> results/<CASE>/compare/
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
DEBS := yade freefem++ libfreefem++
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
CASE ?= smoke
SET ?=
RESUME ?=

.PHONY: setup system venv case check test test-slow bench fig4 fig8 compare clean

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
	$(PY) -m workflow run $(CASE) $(if $(strip $(SET)),--set $(SET)) $(if $(filter 1,$(RESUME)),--resume)

check: venv
	$(PY) -m workflow check $(CASE) $(if $(strip $(SET)),--set $(SET))

test: setup
	$(PY) -m pytest -q

test-slow: setup
	$(PY) -m pytest -q -m slow

bench: setup
	$(PY) -m benchmarks $(BENCH)

fig4: setup
	$(PY) -m workflow fig4 $(if $(strip $(SET)),--set $(SET))

fig8: setup
	$(PY) -m workflow fig8 $(if $(strip $(SET)),--set $(SET))

compare: setup
	$(PY) -m workflow compare $(CASE) $(if $(strip $(SET)),--set $(SET))

clean:
	rm -rf results .pytest_cache
