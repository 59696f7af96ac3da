#!/usr/bin/env bash
# Build the C ABI in release and run the C tests against the static and shared library:
# tests/c/test_ss.c (state-space filter), tests/c/test_controller.c (the paper's
# self-tuning controller loaded from a file exported by Python, checked against the
# Python/Rust outputs that tests/c/make_fixture.py writes) and tests/c/test_spec.c (the spec
# builder: other bases and update algorithms, against files of the same specs).
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
lib="${CARGO_TARGET_DIR:-$root/target}/release"
out="$root/tests/c/build"
cc="${CC:-gcc}"
python="${PYTHON:-python3}"
cflags=(-std=c99 -Wall -Wextra -Werror -O2 -I "$root/crates/hardmount-ffi/include")

cargo build --manifest-path "$root/Cargo.toml" -p hardmount-ffi --release
mkdir -p "$out"
"$python" "$root/tests/c/make_fixture.py" "$out"

for t in test_ss test_controller test_spec; do
    "$cc" "${cflags[@]}" "$root/tests/c/$t.c" "$lib/libhardmount_ffi.a" \
        -lm -lpthread -ldl -o "$out/${t}_static"
    "$cc" "${cflags[@]}" "$root/tests/c/$t.c" -L "$lib" -lhardmount_ffi \
        -Wl,-rpath,"$lib" -lm -o "$out/${t}_shared"
done

for t in test_ss test_controller test_spec; do
    for kind in static shared; do
        echo "$t ($kind):" && "$out/${t}_$kind" "$out"
    done
done
