# tacdex: `make demo` runs the main job, `make test` runs every fast check.
# Both set up what they need: system packages (Debian), a virtual environment in .venv
# with pinned Python packages, and the Rust extension built in release mode.

SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(VENV)/bin/pip
DEPS_STAMP := $(VENV)/.deps-installed
SYS_STAMP := $(VENV)/.system-packages
EXT_STAMP := $(VENV)/.ext-built
RUST_SOURCES := $(shell find crates -name '*.rs' -o -name 'Cargo.toml' 2>/dev/null) Cargo.toml pyproject.toml
# Debian packages the build and the tests need (MuJoCo offscreen rendering on the CPU).
SYSTEM_PACKAGES := libegl1 libgl1-mesa-dri libegl-mesa0 libosmesa6

export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl

.PHONY: all test test-all test-rust test-python demo bench develop clean tracker

all: develop

$(SYS_STAMP):
	@missing=$$(for p in $(SYSTEM_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || echo $$p; done); \
	if [ -n "$$missing" ]; then \
	  echo "installing system packages: $$missing"; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing; \
	fi
	@mkdir -p $(VENV) && touch $@

$(DEPS_STAMP): requirements.txt $(SYS_STAMP)
	@test -x $(PY) || python3 -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	$(PIP) install -q -r requirements.txt
	@touch $@

$(EXT_STAMP): $(DEPS_STAMP) $(RUST_SOURCES)
	$(VENV)/bin/maturin develop --release -q
	@touch $@

develop: $(EXT_STAMP)

# The MediaPipe hand tracker's environment (`tacdex track`; tracker/): pins the project's can't hold.
TRACKER_VENV := .venv-tracker
TRACKER_STAMP := $(TRACKER_VENV)/.deps-installed
$(TRACKER_STAMP): tracker/requirements.txt
	@test -x $(TRACKER_VENV)/bin/python || python3.11 -m venv $(TRACKER_VENV)
	$(TRACKER_VENV)/bin/pip install -q -r tracker/requirements.txt
	@touch $@

tracker: $(TRACKER_STAMP)

test-rust: $(DEPS_STAMP)
	cargo test --release --workspace --exclude tacdex_py -q

test-python: $(EXT_STAMP)
	$(PY) -m pytest -m "not slow" -q

# pytest exits non-zero (5) when no test ran, so an empty run fails `make test`.
test: test-rust test-python

test-all: test-rust $(EXT_STAMP) $(TRACKER_STAMP)
	$(PY) -m pytest -q

demo: $(EXT_STAMP)
	$(PY) -m tacdex.demo --out out/demo

bench: $(EXT_STAMP)
	cargo bench -p tactile_core --bench featurize -- --noplot
	$(PY) benches/featurize.py
	cargo bench -p paxini_protocol --bench decode -- --noplot
	$(PY) benches/driver.py
	$(PY) benches/pretrain.py
	$(PY) benches/policy.py
	$(PY) benches/sim.py

clean:
	cargo clean
	rm -rf $(VENV) $(TRACKER_VENV) out
