# The two commands a fresh machine needs: `make run` and `make test`.
# `make run` installs only what `halfstep serve` needs (halfstep and aiohttp:
# the arm's own machine gets no dev tool); `make test` adds the dev tools
# (ruff, mypy, pytest, playwright, matplotlib, ...) to the same venv.
# The Python: the first 3.11 or newer found (tools/find-pythons: python3.13,
# 3.12, 3.11, python3, then pyenv's), or `make PYTHON=/path/to/python3.x`.
ifeq ($(origin PYTHON),undefined)
PYTHON := $(shell tools/find-pythons --first)
endif
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEV_STAMP := $(VENV)/.installed-dev
# More options for `halfstep serve`: make run ARGS='--port 7700 --config arm.toml'
ARGS :=

NO_PYTHON := make: no Python 3.11 or newer found (tried python3.14 to python3.11, \
  python3, and ~/.pyenv/versions/*/bin/python3). Install one (Debian, Raspberry Pi OS: \
  apt-get install python3 python3-venv) or name it: make PYTHON=/path/to/python3.12 ...

NO_VENV := make: $(PYTHON) -m venv failed; on Debian, apt-get install python3-venv

.PHONY: venv dev browser mosquitto avr run test lint types pytest bench clean test-pythons help

# The runtime: halfstep and its one dependency, aiohttp (pyproject.toml's
# dependencies, no extra). The hardware libraries are extras, installed as
# docs/hardware.md and docs/klipper.md say.
venv: $(STAMP)

# The runtime and the dev tools (pyproject.toml's dev extra), in the same venv.
dev: $(DEV_STAMP)

# Each is re-done when the project's metadata changes; the dev install after
# the runtime one.
$(STAMP): pyproject.toml
	@test -x $(BIN)/python || test -n "$(PYTHON)" || { echo "$(NO_PYTHON)" >&2; exit 1; }
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV) || { echo "$(NO_VENV)" >&2; exit 1; }
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e .
	touch $(STAMP)

$(DEV_STAMP): $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(DEV_STAMP)

run: venv
	$(BIN)/halfstep serve $(ARGS)

lint: dev
	$(BIN)/ruff format --check src tests bench
	$(BIN)/ruff check src tests bench

types: dev
	$(BIN)/mypy --strict src

# The browser tests drive Debian's chromium; Playwright's own downloads are never used.
browser:
	command -v chromium >/dev/null || (apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y chromium)

# The MQTT tests start Debian's mosquitto themselves, on a free loopback port.
# (Debian puts it in /usr/sbin, off a user's PATH.)
mosquitto:
	command -v mosquitto >/dev/null || test -x /usr/sbin/mosquitto || (apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y mosquitto)

# The AVR firmware's tests build it with Debian's avr-gcc and run it in simavr
# (docs/firmware.md); installed here the way chromium is.
AVR_PACKAGES := gcc-avr avr-libc binutils-avr simavr libsimavr-dev
avr:
	command -v avr-gcc >/dev/null && command -v avr-objcopy >/dev/null && test -f /usr/include/simavr/sim_avr.h || (apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y $(AVR_PACKAGES))

# The tests in TEST_JOBS processes side by side (pytest-xdist; default one more
# than the machine's CPUs, since most tests wait on processes and sockets):
# `make test TEST_JOBS=0` runs them in this one process, in file order.
TEST_JOBS := $(shell echo $$(( $$(nproc 2>/dev/null || echo 1) + 1 )))

# Tests marked serial (timing a loaded machine disturbs) run after, alone.
pytest: dev browser mosquitto avr
	$(BIN)/pytest -n $(TEST_JOBS) -m "not serial"
	$(BIN)/pytest -m serial

test: lint types pytest

# The tests on every Python 3.11 or newer found (by default the in-process
# ones; TESTS=tests for all), each in a venv of its own
# (.venv-3.12, ...), the suites side by side (tools/test-pythons). The
# browser tests are left out: they test the page, and they run in `make
# test`; so is tests/test_install.py, which tests the Makefile and PyPI's
# wheels for every Python at once. SKIP_PYTHONS="3.11" leaves versions out
# (CI: the one `make test` has just run on).
test-pythons:
	@SKIP_PYTHONS="$(SKIP_PYTHONS)" TESTS="$(TESTS)" PYTEST_ARGS="$(PYTEST_ARGS)" \
	  MAKE="$(MAKE)" NO_PYTHON="$(NO_PYTHON)" tools/test-pythons

bench: dev
	$(BIN)/python -m bench

clean:
	rm -rf $(VENV) .venv-3.* .mypy_cache .pytest_cache .ruff_cache

help:
	@echo 'make run       .venv with halfstep and aiohttp only, then halfstep serve on the'
	@echo '               simulated robot; more options: make run ARGS="--port 7700 --config arm.toml"'
	@echo 'make test      adds the dev tools to .venv, then lint, types and all the tests'
	@echo '               (in nproc+1 processes; make test TEST_JOBS=0 runs them in one)'
	@echo 'make venv      the runtime install alone (what make run installs)'
	@echo 'make dev       the runtime and the dev tools (what make test installs)'
	@echo 'make test-pythons  the tests on every Python 3.11 or newer, in .venv-3.X'
	@echo 'make bench     the benchmarks (docs/performance.md)'
	@echo 'make clean     removes the venvs and the caches'
	@echo 'make PYTHON=/usr/bin/python3.12 ...  chooses the Python'
