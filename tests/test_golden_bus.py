"""Golden files of the bus code and DBC (hil/codegen_bus.py, hil/dbc.py) for each frame layout the HIL uses.

No design needed: the layouts are built from protocol parameters as the harness builds them from a
controller manifest. ``pytest --update-golden`` rewrites tests/golden/ after an intended change.
"""
from __future__ import annotations

import pytest

from hil import codegen_bus, dbc, protocol

from .golden_files import check_golden

CASES = {
    # the robust structure's frames (tick + 2 encoder counts), CAN FD with int32 signals and classic CAN
    "bus_robust_fd": dict(fd=True, sensor_bits=32, torque_shift=22, encoders=2),
    "bus_robust_classic": dict(fd=False, torque_shift=22, encoders=2),
    # the exact structure's frames: 3+3 and 2+2 modes (2 x 8 and 2 x 6 states), int32 on CAN FD
    "bus_exact_fd_3x3": dict(fd=True, sensor_bits=32, torque_shift=16, q_shifts=[28, 28, 30, 31, 31, 30, 31, 31],
                             qd_shifts=[24, 24, 26, 27, 28, 26, 27, 28]),
    "bus_exact_fd_2x2": dict(fd=True, sensor_bits=32, torque_shift=16, q_shifts=[28, 28, 30, 31, 30, 31],
                             qd_shifts=[24, 24, 26, 27, 26, 27], n_modes=(2, 2)),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bus_code_and_dbc_match_golden(case, tmp_path, update_golden):
    proto = protocol.build_protocol(**CASES[case])
    files = dict(codegen_bus.render_bus_sources(proto))
    files["bus.dbc"] = dbc.write_dbc(proto, tmp_path / "bus.dbc").read_text()
    check_golden(case, files, update_golden)


def test_golden_check_fails_on_a_change(tmp_path, monkeypatch):
    from tests import golden_files
    monkeypatch.setattr(golden_files, "GOLDEN", tmp_path)
    golden_files.check_golden("c", {"a.c": "int a;\n"}, update=True)
    golden_files.check_golden("c", {"a.c": "int a;\n"}, update=False)
    with pytest.raises(AssertionError, match="differs from tests/golden/c/a.c"):
        golden_files.check_golden("c", {"a.c": "int b;\n"}, update=False)
    with pytest.raises(AssertionError, match="files"):
        golden_files.check_golden("c", {"a.c": "int a;\n", "b.c": ""}, update=False)
    with pytest.raises(AssertionError, match="no golden files"):
        golden_files.check_golden("d", {"a.c": ""}, update=False)
