PYTHON ?= python3
PIP ?= $(PYTHON) -m pip
PREFIX ?= /usr/local
DESTDIR ?=

.PHONY: test install-test test-rust test-c test-python reproduce install-c

test: install-test test-rust test-c test-python

# Chromium (Debian's package) runs tests/test_report_browser.py; installed when missing.
install-test:
	command -v chromium >/dev/null 2>&1 || { apt-get update && apt-get install -y chromium; }
	$(PIP) install --quiet --upgrade ".[test]"

test-rust:
	cargo test --workspace

test-c:
	bash tests/c/run.sh

# The C library for users: libhardmount_ffi.a and .so, hardmount.h and hardmount.pc under
# $(DESTDIR)$(PREFIX) (examples/c/README.md).
install-c:
	PREFIX="$(PREFIX)" DESTDIR="$(DESTDIR)" bash scripts/install-c.sh

test-python:
	$(PYTHON) -m pytest -q tests

reproduce:
	hardmount reproduce
