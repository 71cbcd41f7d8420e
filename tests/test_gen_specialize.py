"""``invctl generate --specialize`` on the real laws (issue 10 defect: it had no test there).

--specialize prints add/sub/mul/neg/rescale with shifts known at generation time as straight-line
code instead of calls to the generic primitives; the integer IR stays the same, so the C must equal
the Python integer model bit for bit on the same inputs, and the printed law
must really be different code (the plain build's bit-exactness is verify's, tests/test_gen_*.py). Runs on the checked-in designs (no design run): the paper's exact
law (3+3 modes, 2 kHz) and the robust structure's law (1 kHz)."""
from __future__ import annotations


import numpy as np
import pytest

from codegen.ctrlgen.emit import render_all
from codegen.ctrlgen.generate import Options, build_controller
from codegen.ctrlgen.verify import build
from codegen.fixedpoint import evaluate

from .fixture_designs import FIXTURES

N = 4000


def _samples(c, seed: int) -> dict[str, np.ndarray]:
    if c.structure == "robust":
        from codegen.ctrlgen import robust
        return robust.samples(c.spec, c.tables, c.nominal_x, N, seed=seed)
    from codegen.ctrlgen import envelope
    return envelope.samples(c.spec, c.tables, c.nominal_x, N, seed=seed)


def _law_c(lib_ffi, c, X: np.ndarray):
    from codegen.ctrlgen.verify import CController
    from codegen.ctrlgen.verify_robust import RobustCController
    cls = RobustCController if c.structure == "robust" else CController
    return cls(*lib_ffi).law_batch(X)


@pytest.mark.parametrize("fixture", ["design_exact", "design_small"])
def test_specialized_law_is_bit_exact(fixture):
    plain = build_controller(FIXTURES / fixture, Options())
    spec = build_controller(FIXTURES / fixture, Options(specialize=True))
    files_plain, files_spec = render_all(plain), render_all(spec)
    assert files_spec["ivc_law.c"] != files_plain["ivc_law.c"]
    assert files_spec["ivc_law.c"].count("ivc_mul_q(") < files_plain["ivc_law.c"].count("ivc_mul_q(")
    smp = _samples(spec, seed=11)
    qi = evaluate.quantize_inputs(spec.program, spec.formats, smp)
    X = np.stack([qi[k] for k in spec.program.inputs], axis=1)
    out, fl_py = evaluate.eval_int(spec.program, spec.formats, qi)
    u_py = np.stack([out[k] for k in spec.program.outputs], axis=1)
    u_c, fl_c = _law_c(build(files_spec), spec, X)
    np.testing.assert_array_equal(u_c, u_py)
    np.testing.assert_array_equal(fl_c, fl_py)
    assert not fl_py.any()      # envelope samples: nothing saturates
