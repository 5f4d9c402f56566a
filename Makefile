# Two commands do all set-up on a fresh machine:  make demo  and  make test.
# Each creates/refreshes .venv and installs what it needs (Debian packages included).

PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
# Extras the tests need: the simulator (MuJoCo, MuJoCo Warp on the CPU), the robot side (odometry's Socket.IO),
# WBC training (rsl-rl, trajectory importers) and the diffusion policy's model (diffusers; no timm, see pyproject).
TEST_EXTRAS ?= dev,sim,robot,train,policy
# Debian packages: headless rendering of the wrist camera (EGL with Mesa's software rasteriser); a C compiler for
# the bus hot path (umi_core._wire).
APT_PACKAGES ?= libegl1 libegl-mesa0 libgl1-mesa-dri gcc

STAMP := $(VENV)/.installed-$(TEST_EXTRAS)

.PHONY: demo test venv apt proto lint clean

# _wire.c: pip install compiles it (the bus hot path, optional); an edit must rebuild it.
$(STAMP): pyproject.toml Makefile src/umi_core/_wire.c
	@if [ -n "$(APT_PACKAGES)" ]; then \
	  missing=$$(for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || echo $$p; done); \
	  if [ -n "$$missing" ]; then apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing; fi; \
	fi
	@[ -x $(BIN)/python ] || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	# torch (when an extra asks for it) is pinned to 2.13.0, whose CPU build these machines hold offline.
	$(BIN)/python -m pip install -q --no-compile -e ".[$(TEST_EXTRAS)]"
	# Byte-compiled on every core (pip compiles one file at a time: ~50 s of a 2-core install, ~30 s this way).
	# Files that are not Python 3 (a few packages ship templates) fail here as they do under pip: ignored.
	@$(BIN)/python -m compileall -q -j 0 $(VENV)/lib > /dev/null 2>&1 || true
	@rm -f $(VENV)/.installed-*
	@touch $@

venv: $(STAMP)

# The main job in simulation: brings up compose/sim.yaml, shows what runs, records it, shuts it down.
demo: $(STAMP)
	$(BIN)/umi demo compose/sim.yaml

test: $(STAMP)
	$(BIN)/ruff check src tests tools services robots
	# The slowest tests are listed: CI's log shows where its time goes (the 20-minute aim on 2 cores).
	$(BIN)/python -m pytest -q --durations=15

# Regenerate src/umi_msgs from proto/ (tests fail if the committed code drifts from this).
proto: $(STAMP)
	$(BIN)/python -m umi_core.protogen

lint: $(STAMP)
	$(BIN)/ruff check src tests tools services robots

clean:
	rm -rf $(VENV) .pytest_cache src/umi_core/_wire*.so
