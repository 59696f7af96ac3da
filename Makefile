PYTHON ?= python3
PIP ?= $(PYTHON) -m pip

.PHONY: test install-test test-rust test-c test-python reproduce

test: install-test test-rust test-c test-python

install-test:
	$(PIP) install --quiet --upgrade ".[test]"

test-rust:
	cargo test --workspace

test-c:
	bash tests/c/run.sh

test-python:
	$(PYTHON) -m pytest -q tests

reproduce:
	hardmount reproduce
