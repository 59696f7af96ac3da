PYTHON ?= python3
PIP ?= $(PYTHON) -m pip

.PHONY: test install-test test-rust test-c test-python reproduce

test: install-test test-rust test-c test-python

# Chromium (Debian's package) runs tests/test_report_browser.py; installed when missing.
install-test:
	command -v chromium >/dev/null 2>&1 || { apt-get update && apt-get install -y chromium; }
	$(PIP) install --quiet --upgrade ".[test]"

test-rust:
	cargo test --workspace

test-c:
	bash tests/c/run.sh

test-python:
	$(PYTHON) -m pytest -q tests

reproduce:
	hardmount reproduce
