"""The simulator kernel's printed C that ships with the package (so a fresh install designs the default
mode count without the sympy derivation) is what the derivation prints now.

    pytest tests/test_kernel_source.py --update-golden     # after a change to the model or its printer
"""
from __future__ import annotations

import pytest

from codegen.model import arm as A


@pytest.mark.parametrize("modes", A.SHIPPED_KERNELS, ids=lambda m: f"{m[0]}+{m[1]} modes")
def test_the_shipped_kernel_is_what_the_derivation_prints(modes, update_golden):
    from codegen.model.csource import model_c_source
    n1, n2 = modes
    src, cdef = model_c_source(A.symbolic_arm(n1, n2))
    c_path, cdef_path = A.shipped_kernel_paths(n1, n2)
    if update_golden:
        c_path.write_text(A.shipped_kernel_header(n1, n2) + src)
        cdef_path.write_text(cdef)
    assert A.shipped_kernel_source(n1, n2) == (src, cdef), (
        f"{c_path.name} is stale: pytest tests/test_kernel_source.py --update-golden rewrites it")


def test_a_shipped_kernel_of_other_versions_is_ignored(monkeypatch):
    """A file printed at another derivation version is not used (the kernel is derived instead)."""
    assert A.shipped_kernel_source(3, 3) is not None
    monkeypatch.setattr(A._names, "DERIVATION_VERSION", A._names.DERIVATION_VERSION + 1)
    assert A.shipped_kernel_source(3, 3) is None
    assert A.shipped_kernel_source(2, 2) is None
    assert A.shipped_kernel_source(4, 4) is None       # not shipped: derived on first use
