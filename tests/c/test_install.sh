#!/usr/bin/env bash
# The C library as a user gets it: `make install-c` into a temporary prefix (and once more
# under a DESTDIR), examples/c/step_controller.c compiled against the installed copy with
# pkg-config, shared and static, then run on a controller exported by the installed Python
# package, and on the shipped identified example's controller file (hardmount.examples.
# identified_rig), and checked against Python's outputs (tests/c/check_example.py).
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cc="${CC:-cc}"
python="${PYTHON:-python3}"
command -v pkg-config >/dev/null 2>&1 ||
    { echo "test_install: pkg-config is missing (make install-test installs it)" >&2; exit 1; }
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
prefix="$tmp/prefix"

make -C "$root" --no-print-directory install-c PREFIX="$prefix"
for f in lib/libhardmount_ffi.a lib/libhardmount_ffi.so include/hardmount.h lib/pkgconfig/hardmount.pc; do
    [ -f "$prefix/$f" ] || { echo "test_install: $prefix/$f was not installed" >&2; exit 1; }
done
cmp "$root/crates/hardmount-ffi/include/hardmount.h" "$prefix/include/hardmount.h"

export PKG_CONFIG_PATH="$prefix/lib/pkgconfig"
pkg-config --exists --print-errors hardmount
libdir="$(pkg-config --variable=libdir hardmount)"
[ "$libdir" = "$prefix/lib" ] || { echo "test_install: libdir $libdir, want $prefix/lib" >&2; exit 1; }

# The commands of examples/c/README.md. Shared: the loader finds the library through the
# rpath (a system prefix needs neither that nor PKG_CONFIG_PATH).
cflags=(-std=c99 -pedantic -Wall -Wextra -Werror)
example="$root/examples/c/step_controller.c"
# shellcheck disable=SC2046 # pkg-config's output is meant to be split
"$cc" "${cflags[@]}" "$example" $(pkg-config --cflags --libs hardmount) -Wl,-rpath,"$libdir" \
    -o "$tmp/step_controller_shared"
# Static: the archive itself, then what the .pc says a static link needs (Libs.private).
private=()
for flag in $(pkg-config --static --libs-only-l hardmount); do
    [ "$flag" = -lhardmount_ffi ] || private+=("$flag")
done
# shellcheck disable=SC2046
"$cc" "${cflags[@]}" "$example" $(pkg-config --cflags hardmount) "$libdir/libhardmount_ffi.a" \
    "${private[@]}" -o "$tmp/step_controller_static"
needed() { readelf -d "$1" | grep -c 'NEEDED.*libhardmount_ffi' || true; }
[ "$(needed "$tmp/step_controller_shared")" = 1 ] && [ "$(needed "$tmp/step_controller_static")" = 0 ] ||
    { echo "test_install: the shared build must load libhardmount_ffi.so, the static one not" >&2; exit 1; }
ldd "$tmp/step_controller_shared" | grep -q "=> $libdir/libhardmount_ffi.so" ||
    { echo "test_install: the shared build does not load $libdir/libhardmount_ffi.so" >&2; exit 1; }

"$python" "$root/tests/c/check_example.py" "$tmp" "$(pkg-config --modversion hardmount)" \
    "$tmp/step_controller_shared" "$tmp/step_controller_static"

# DESTDIR stages the same files; the .pc names the final prefix, and nothing lands there.
final="/opt/hardmount-install-test-$$"
[ ! -e "$final" ] || { echo "test_install: $final exists already" >&2; exit 1; }
make -C "$root" --no-print-directory install-c PREFIX="$final" DESTDIR="$tmp/stage" >/dev/null
for f in lib/libhardmount_ffi.a lib/libhardmount_ffi.so include/hardmount.h; do
    cmp "$prefix/$f" "$tmp/stage$final/$f" || { echo "test_install: DESTDIR: $f differs or is missing" >&2; exit 1; }
done
grep -qx "prefix=$final" "$tmp/stage$final/lib/pkgconfig/hardmount.pc" && [ ! -e "$final" ] ||
    { echo "test_install: DESTDIR: no prefix=$final in hardmount.pc, or files outside DESTDIR" >&2; exit 1; }
echo "test_install: make install-c (PREFIX and DESTDIR), pkg-config shared and static builds, example = Python: ok"
