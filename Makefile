PYTHON ?= python3
PIP ?= $(PYTHON) -m pip
PREFIX ?= /usr/local
DESTDIR ?=

.PHONY: test install-test test-rust test-c test-python test-kernel-paths reproduce install-c

test: install-test test-rust test-c test-python test-kernel-paths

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

# --durations=25: the slowest tests, so that a test grown slow shows up.
test-python:
	$(PYTHON) -m pytest -q --durations=25 tests

# The kernels on every path this machine has (tests/kernel_paths.py: avx512, avx2, scalar;
# another machine may pick any of them), each forced in turn for the Python tests that run
# the kernels (tests/conftest.py reads HARDMOUNT_TEST_KERNEL_PATH). The Rust core's tests
# run in test-rust with runtime dispatch (the detected path, and the scalar path beside it
# through simd::run_on) and here built without the simd feature (the scalar path alone);
# the Rust tests cannot force avx2 on an AVX-512 machine, the Python ones can.
KERNEL_TESTS = tests/test_kernel_paths.py tests/test_selftuning_sim.py tests/test_lanes.py \
	tests/test_reference_paths.py tests/test_export.py tests/test_core_bindings.py tests/test_hybrid.py \
	tests/test_fxlms.py tests/test_guard_rails.py

test-kernel-paths:
	cargo test -p hardmount-core --features simd
	paths="$$($(PYTHON) tests/kernel_paths.py)" && test -n "$$paths" && for path in $$paths; do \
		echo "kernel path $$path:"; \
		HARDMOUNT_TEST_KERNEL_PATH=$$path $(PYTHON) -m pytest -q $(KERNEL_TESTS) || exit 1; \
	done

reproduce:
	hardmount reproduce
