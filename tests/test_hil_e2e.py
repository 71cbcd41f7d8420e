"""E2E profiles against an independent oracle, and their error detection on our frame sizes.

The oracle is the ``autosar-e2e`` PyPI package (module ``e2e``, a C implementation of the AUTOSAR
E2E library); ours are hil/e2e.py and firmware_c/node/ivc_e2e.c (through cffi).
"""
from __future__ import annotations

import importlib.util
import itertools
import random

import cffi
import pytest

from codegen.common.resources import firmware_dir
from hil import e2e, protocol

# the oracle's top-level module is also called e2e: import its submodules without binding that name.
# Not skipped when missing: scripts/setup.sh installs it (the test extra: pip install autosar-e2e)
oracle_p01 = importlib.import_module("e2e.p01")
oracle_p05 = importlib.import_module("e2e.p05")

N_FRAMES = 10_000

CDEF = """
uint8_t ivc_crc8_p01(uint16_t data_id, const uint8_t *data_after_crc, size_t n);
uint16_t ivc_crc16_p05(uint16_t data_id, const uint8_t *data_after_crc, size_t n);
void ivc_e2e_protect(uint8_t profile, uint16_t data_id, uint8_t *data, size_t len, uint16_t seq);
"""


@pytest.fixture(scope="module")
def clib(tmp_path_factory):
    out = tmp_path_factory.mktemp("cffi_e2e")
    ffi = cffi.FFI()
    ffi.cdef(CDEF)
    fw = firmware_dir("node")
    ffi.set_source("_ivc_e2e_only", '#include "ivc_e2e.h"', sources=[str(fw / "ivc_e2e.c")],
                   include_dirs=[str(fw)], extra_compile_args=["-std=c99", "-Wall", "-Werror"])
    path = ffi.compile(tmpdir=str(out))
    spec = importlib.util.spec_from_file_location("_ivc_e2e_only", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.ffi, mod.lib


def _profiles_used() -> list[tuple[int, int]]:
    """(profile, frame length) of every part of every layout the HIL builds."""
    used = set()
    for fd, bits in ((True, 24), (True, 32), (False, 24)):
        for p in protocol.build_protocol(fd=fd, sensor_bits=bits).parts:
            used.add((p.profile, p.length))
    return sorted(used)


def test_every_profile_in_use_is_covered():
    profiles = {p for p, _ in _profiles_used()}
    assert profiles == {e2e.P01, e2e.P05}


@pytest.mark.parametrize("profile,length", _profiles_used())
def test_protect_and_check_agree_with_autosar_e2e(clib, profile, length):
    """10,000 random frames: Python and C protect like the oracle; the oracle accepts ours and
    our checks accept the oracle's; a corrupted CRC is refused by all three."""
    ffi, lib = clib
    rng = random.Random(1000 * profile + length)
    for _ in range(N_FRAMES):
        data_id = rng.randrange(1 << 16)
        seq = rng.randrange(e2e.SEQ_MOD[profile])
        buf = bytearray(rng.randbytes(length))
        e2e.protect(profile, data_id, buf, seq)
        cbuf = ffi.new(f"uint8_t[{length}]", bytes(buf))
        lib.ivc_e2e_protect(profile, data_id, cbuf, length, seq)
        ref = bytearray(buf)
        if profile == e2e.P01:
            oracle_p01.e2e_p01_protect(ref, data_id, increment_counter=False)
            assert oracle_p01.e2e_p01_check(bytearray(buf), data_id)
        else:
            oracle_p05.e2e_p05_protect(ref, data_id, increment_counter=False)
            assert oracle_p05.e2e_p05_check(bytes(buf), data_id)
        assert bytes(buf) == bytes(ref) == bytes(ffi.buffer(cbuf))
        assert e2e.crc_ok(profile, data_id, bytes(ref)) and e2e.seq_of(profile, bytes(ref)) == seq
        bad = bytearray(ref)
        bad[0] ^= 1 << rng.randrange(8)
        assert not e2e.crc_ok(profile, data_id, bytes(bad))
        if profile == e2e.P01:
            assert not oracle_p01.e2e_p01_check(bad, data_id)
        else:
            assert not oracle_p05.e2e_p05_check(bytes(bad), data_id)


def _syndromes(profile: int, length: int) -> list[int]:
    """Error syndrome of each bit of a frame: an error pattern passes the CRC iff the XOR of its
    bits' syndromes is 0 (the CRC is affine, so this holds for every frame content and data id)."""
    if profile == e2e.P01:
        zero = e2e.crc8_p01(0, bytes(length - 1))
        crc_bits = 8
        body = lambda b: e2e.crc8_p01(0, b) ^ zero  # noqa: E731
        start = 1
    else:
        zero = e2e.crc16_p05(0, bytes(length - 2))
        crc_bits = 16
        body = lambda b: e2e.crc16_p05(0, b) ^ zero  # noqa: E731
        start = 2
    syn = [1 << i for i in range(crc_bits)]        # a flipped CRC bit flips that bit of the stored CRC
    for byte in range(start, length):
        for bit in range(8):
            b = bytearray(length - start)
            b[byte - start] = 1 << bit
            syn.append(body(bytes(b)))
    return syn


def _undetected(syn: list[int], weight: int) -> int:
    if weight == 2:
        seen: dict[int, int] = {}
        for s in syn:
            seen[s] = seen.get(s, 0) + 1
        return sum(n * (n - 1) // 2 for n in seen.values())
    assert weight == 3
    index = {s: i for i, s in enumerate(syn)}  # syndromes of single bits are distinct here (HD >= 3)
    assert len(index) == len(syn)
    return sum(1 for i, j in itertools.combinations(range(len(syn)), 2)
               if index.get(syn[i] ^ syn[j], -1) > j)


def test_two_bit_errors_in_a_64_byte_frame():
    """Audit finding: CRC-8 on a 64-byte frame lets 259 of the 130,816 two-bit errors through;
    the Profile 5 CRC-16 the 64-byte frames use now catches all of them."""
    assert _undetected(_syndromes(e2e.P01, 64), 2) == 259
    assert _undetected(_syndromes(e2e.P05, 64), 2) == 0
    # and the same, frame by frame through the real check, on one random 64-byte sensor frame
    rng = random.Random(7)
    part = protocol.build_protocol(fd=True).group("sensor").parts[0]
    assert (part.length, part.profile) == (64, e2e.P05)
    frame = bytearray(rng.randbytes(64))
    e2e.protect(part.profile, part.data_id, frame, 5)
    passed = 0
    for i, j in itertools.combinations(range(64 * 8), 2):
        f = bytearray(frame)
        f[i // 8] ^= 1 << (i % 8)
        f[j // 8] ^= 1 << (j % 8)
        passed += e2e.crc_ok(part.profile, part.data_id, bytes(f))
    assert passed == 0


@pytest.mark.parametrize("profile,length", _profiles_used())
def test_hamming_distance_on_every_frame_used(profile, length):
    """Profile 5 frames: no 1-, 2- or 3-bit error passes (HD >= 4).  Profile 1 (classic CAN only):
    no 1- or 2-bit error passes, but CRC-8 0x1D has HD 3 at these lengths (recorded, see hil/e2e.py)."""
    syn = _syndromes(profile, length)
    assert 0 not in syn
    assert _undetected(syn, 2) == 0
    n3 = _undetected(syn, 3)
    if profile == e2e.P05:
        assert n3 == 0
    else:
        assert length <= e2e.P01_MAX_LEN
        assert n3 == {4: 18, 6: 87, 8: 198}[length]
