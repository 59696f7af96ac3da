#!/usr/bin/env bash
# Build the C ABI in release and run tests/c/test_ss.c against the static and shared library.
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
lib="${CARGO_TARGET_DIR:-$root/target}/release"
out="$root/tests/c/build"
cc="${CC:-gcc}"
cflags=(-std=c99 -Wall -Wextra -Werror -O2 -I "$root/crates/hardmount-ffi/include")

cargo build --manifest-path "$root/Cargo.toml" -p hardmount-ffi --release
mkdir -p "$out"

"$cc" "${cflags[@]}" "$root/tests/c/test_ss.c" "$lib/libhardmount_ffi.a" \
    -lm -lpthread -ldl -o "$out/test_ss_static"
"$cc" "${cflags[@]}" "$root/tests/c/test_ss.c" -L "$lib" -lhardmount_ffi \
    -Wl,-rpath,"$lib" -lm -o "$out/test_ss_shared"

echo "static:" && "$out/test_ss_static"
echo "shared:" && "$out/test_ss_shared"
