# Two commands do all set-up on a fresh machine:  make demo  and  make test.
# Each creates/refreshes .venv and installs what it needs (Debian packages included).

PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
# Extras the tests need; later issues add sim/train/desktop as their tests arrive.
TEST_EXTRAS ?= dev
# Debian packages needed by the installed extras (none yet: the bus, launcher and recorder are pure Python wheels).
APT_PACKAGES ?=

STAMP := $(VENV)/.installed-$(TEST_EXTRAS)

.PHONY: demo test venv apt proto lint clean

$(STAMP): pyproject.toml Makefile
	@if [ -n "$(APT_PACKAGES)" ]; then \
	  missing=$$(for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || echo $$p; done); \
	  if [ -n "$$missing" ]; then apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing; fi; \
	fi
	@[ -x $(BIN)/python ] || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	# torch (when an extra asks for it) is pinned to 2.13.0, whose CPU build these machines hold offline.
	$(BIN)/python -m pip install -q -e ".[$(TEST_EXTRAS)]"
	@rm -f $(VENV)/.installed-*
	@touch $@

venv: $(STAMP)

# The main job in simulation: brings up compose/sim.yaml, shows what runs, records it, shuts it down.
demo: $(STAMP)
	$(BIN)/umi demo compose/sim.yaml

test: $(STAMP)
	$(BIN)/ruff check src tests tools
	$(BIN)/python -m pytest -q

# Regenerate src/umi_msgs from proto/ (tests fail if the committed code drifts from this).
proto: $(STAMP)
	$(BIN)/python -m umi_core.protogen

lint: $(STAMP)
	$(BIN)/ruff check src tests tools

clean:
	rm -rf $(VENV) .pytest_cache
