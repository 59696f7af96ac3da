PYTHON ?= python3
PIP ?= $(PYTHON) -m pip
PREFIX ?= /usr/local
DESTDIR ?=

.PHONY: test install-test test-rust test-c test-python reproduce install-c

test: install-test test-rust test-c test-python

# Debian packages, installed when missing: chromium (tests/test_report_browser.py) and
# pkg-config (tests/c/test_install.sh).
install-test:
	command -v chromium >/dev/null 2>&1 || { apt-get update && apt-get install -y chromium; }
	command -v pkg-config >/dev/null 2>&1 || { apt-get update && apt-get install -y pkg-config; }
	$(PIP) install --quiet --upgrade ".[test]"

test-rust:
	cargo test --workspace

# tests/c/test_install.sh installs the C library into a temporary prefix and builds and
# runs examples/c/step_controller.c against it.
test-c:
	bash tests/c/run.sh
	PYTHON="$(PYTHON)" bash tests/c/test_install.sh

# The C library for users: libhardmount_ffi.a and .so, hardmount.h and hardmount.pc under
# $(DESTDIR)$(PREFIX) (examples/c/README.md).
install-c:
	PREFIX="$(PREFIX)" DESTDIR="$(DESTDIR)" bash scripts/install-c.sh

test-python:
	$(PYTHON) -m pytest -q tests

reproduce:
	hardmount reproduce
