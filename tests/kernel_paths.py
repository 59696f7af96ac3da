"""Print the kernel paths this machine has, best first, one a line (for `make test-kernel-paths`):
each one that forcing it really gives (avx512, avx2, scalar; forcing a path the CPU lacks gives
the best it has below it)."""
from hardmount import _core

for path in ("avx512", "avx2", "scalar"):
    _core.set_kernel_path(path)
    if _core.kernel_path() == path:
        print(path)
_core.set_kernel_path("auto")
