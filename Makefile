# Two commands set up and run everything on a fresh Debian machine:
#   make demo   install, build the FMUs, run the default scenario with its report
#   make test   install, build the FMUs, run the whole test suite
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
FMU_STAMP := build/fmus/.built
SUDO   := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

.PHONY: demo test fmus setup bench clean

setup: $(STAMP)

# open3d's wheels link against libusb-1.0 (the one system library we need).
$(STAMP): requirements.txt pyproject.toml
	@dpkg -s libusb-1.0-0 >/dev/null 2>&1 || { \
	  echo "installing libusb-1.0-0 (needed by open3d)"; \
	  export DEBIAN_FRONTEND=noninteractive; \
	  $(SUDO) apt-get install -y -q --no-install-recommends libusb-1.0-0 \
	  || { $(SUDO) apt-get update -q && $(SUDO) apt-get install -y -q --no-install-recommends libusb-1.0-0; }; }
	@[ -x $(PY) ] || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q -r requirements.txt
	$(PY) -m pip install -q --no-deps -e .
	@touch $(STAMP)

# Rebuild the FMUs whenever an adapter or a model changes.
$(FMU_STAMP): $(STAMP) build_fmus.py $(wildcard fmus/*.py fmus/*.txt models/*.py models/data/*)
	$(PY) build_fmus.py --out build/fmus
	@touch $(FMU_STAMP)

fmus: $(FMU_STAMP)

demo: $(FMU_STAMP)
	$(VENV)/bin/cosim run cosim/scenarios/free.toml --out results/free --force

test: $(FMU_STAMP)
	$(PY) -m pytest -q

bench: $(FMU_STAMP)
	$(PY) bench/bench_master.py

clean:
	rm -rf build results
