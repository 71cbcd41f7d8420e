"""The numerical flexible-arm model: symbolic derivation (cached) turned into a C kernel.

``ArmModel.get(n1, n2)`` derives the equations once per mode count (and per
derivation version), pickles the sympy result and the printed C in the cache
directory, and compiles the kernel; later runs load both in well under a second.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from codegen.model import names as _names
from codegen.common.cache import cache_dir, cached_pickle, file_lock
from codegen.common.cbuild import compile_module, host_arch_flags, load_module
from codegen.common.resources import package_file

if TYPE_CHECKING:
    from codegen.model.derive import SymbolicArm


def _symbolic_path(n1: int, n2: int):
    return cache_dir() / f"arm-symbolic-n{n1}-{n2}-v{_names.DERIVATION_VERSION}.pkl"


@lru_cache(maxsize=None)
def symbolic_arm(n1: int, n2: int) -> SymbolicArm:
    """The derived sympy model, from the on-disk cache when present."""
    from codegen.model import derive     # sympy: only where the symbolic model is needed, not for the kernel
    return cached_pickle(_symbolic_path(n1, n2).name, lambda: derive.derive(n1, n2))


#: The kernel's lane vectors use the host's vector instructions (host_arch_flags); the numbers stay
#: those of plain x86-64 code: -ffp-contract=off (compile_module's base flags) forbids fused
#: multiply-add, and -fno-tree-vectorize keeps gcc 12's vectorizer from forming one anyway (its SLP
#: pass turns path_eval's rotation into vfmaddsub despite -ffp-contract=off, which moved
#: ivm_law's last bits; the lanes are explicit vector types and need no vectorizer).
#: -Wno-psabi: lane vectors wider than a host's registers are passed in memory, which is fine here.
LANE_CFLAGS = ("-fno-tree-vectorize", "-Wno-psabi", *host_arch_flags())


#: Mode counts whose printed kernel ships with the package (codegen/model/csim/), so a fresh install
#: designs them without the sympy derivation and CSE (13 s of a 23 s cold `invctl design`).
#: tests/test_kernel_source.py checks each file against a fresh derivation (--update-golden rewrites it).
SHIPPED_KERNELS = ((3, 3), (2, 2))


def shipped_kernel_paths(n1: int, n2: int) -> tuple[Path, Path]:
    stem = f"ivm_model_n{n1}_{n2}"
    return package_file("model", "csim", stem + ".c"), package_file("model", "csim", stem + ".cdef")


def shipped_kernel_header(n1: int, n2: int) -> str:
    """The first line of a shipped kernel file: the versions it was printed at (a file of other
    versions is ignored, and the kernel is derived)."""
    return (f"/* invctl shipped kernel: {n1}+{n2} modes, derivation v{_names.DERIVATION_VERSION}, kernel source "
            f"v{_names.KERNEL_SOURCE_VERSION}; tests/test_kernel_source.py --update-golden rewrites it */\n")


def shipped_kernel_source(n1: int, n2: int) -> tuple[str, str] | None:
    """``(c_source, cdef)`` shipped for these mode counts at the current versions, else None."""
    c_path, cdef_path = shipped_kernel_paths(n1, n2)
    if (n1, n2) not in SHIPPED_KERNELS or not c_path.is_file() or not cdef_path.is_file():
        return None
    text, head = c_path.read_text(), shipped_kernel_header(n1, n2)
    if not text.startswith(head):
        return None
    return text[len(head):], cdef_path.read_text()


@lru_cache(maxsize=None)
def _kernel_source(n1: int, n2: int) -> tuple[str, str]:
    shipped = shipped_kernel_source(n1, n2)
    if shipped is not None:
        return shipped
    path = cache_dir() / f"arm-kernel-n{n1}-{n2}-v{_names.DERIVATION_VERSION}-k{_names.KERNEL_SOURCE_VERSION}.c"
    cdef_path = path.with_suffix(".cdef")
    with file_lock(path.name):
        if path.exists() and cdef_path.exists():
            return path.read_text(), cdef_path.read_text()
        from codegen.model.csource import model_c_source
        src, cdef = model_c_source(symbolic_arm(n1, n2))
        path.with_suffix(".tmp").write_text(src)
        path.with_suffix(".tmp").replace(path)
        cdef_path.write_text(cdef)
        return src, cdef


@dataclass(frozen=True)
class ArmModel:
    """Numerical model functions for ``n1 + n2`` assumed modes; parameters are passed per call."""

    n1: int
    n2: int
    lib: object
    ffi: object

    @staticmethod
    @lru_cache(maxsize=None)
    def get(n1: int = 3, n2: int = 3) -> "ArmModel":
        return ArmModel.build(n1, n2)

    @staticmethod
    def build(n1: int, n2: int, extra_cflags: tuple[str, ...] = (), sanitize: bool = False) -> "ArmModel":
        """The kernel built (or found in the cache) with ``extra_cflags`` after the usual ones, or with
        ASan and UBSan (``sanitize``: load it only in a process run by ``cbuild.run_sanitized``); tests
        use it for instrumented variants (``get`` is the one everything else shares)."""
        model_src, model_cdef = _kernel_source(n1, n2)
        header = package_file("model", "csim", "closed_loop.h").read_text()
        kernel = package_file("model", "csim", "closed_loop.c").read_text()
        proto = "\n".join(line for line in model_src.splitlines() if line.startswith("void ivm_"))
        model_h = (
            f"#ifndef IVM_MODEL_H\n#define IVM_MODEL_H\n#define IVM_N {2 + n1 + n2}\n"
            f"#define IVM_NP {len(_names.param_names(n1, n2))}\n"
            + "\n".join(p + ";" for p in proto.splitlines()) + "\n#endif\n"
        )
        # one translation unit, so the integrator inlines the model's functions
        main = '#include "ivm_model.c"\n#include "closed_loop.c"\n'
        sources = {"ivm_model.c": model_src, "ivm_model.h": model_h, "closed_loop.c": kernel,
                   "closed_loop.h": header, "main.c": main}
        built = compile_module(sources, model_cdef + "\n" + _strip_preprocessor(header),
                               preamble=main, stem="_ivm_kernel", strict=False, units=(), sanitize=sanitize,
                               extra_cflags=["-fopenmp", "-Wall", "-Wextra", "-Wno-unused-parameter", *LANE_CFLAGS,
                                             *extra_cflags],
                               extra_ldflags=["-fopenmp"])
        ffi, lib = load_module(built)
        return ArmModel(n1, n2, lib, ffi)

    @property
    def n(self) -> int:
        return 2 + self.n1 + self.n2

    @property
    def n_params(self) -> int:
        return len(_names.param_names(self.n1, self.n2))

    # -- pointwise evaluation (one state) ---------------------------------------------------
    def _ptr(self, a: np.ndarray):
        return self.ffi.cast("double *", self.ffi.from_buffer(a))

    def _vec(self, a) -> np.ndarray:
        return np.ascontiguousarray(a, dtype=float)

    def mass(self, q, p) -> np.ndarray:
        out = np.empty((self.n, self.n))
        self.lib.ivm_mass(self._ptr(self._vec(q)), self._ptr(self._vec(p)), self._ptr(out))
        return out

    def forces(self, q, qd, p) -> np.ndarray:
        out = np.empty(self.n)
        self.lib.ivm_forces(self._ptr(self._vec(q)), self._ptr(self._vec(qd)), self._ptr(self._vec(p)), self._ptr(out))
        return out

    def output(self, q, p) -> tuple[np.ndarray, np.ndarray]:
        y = np.empty(2)
        J = np.empty((2, self.n))
        self.lib.ivm_output(self._ptr(self._vec(q)), self._ptr(self._vec(p)), self._ptr(y), self._ptr(J))
        return y, J

    def output_many(self, q, p) -> np.ndarray:
        """The controlled point ``y`` at each row of ``q`` (``(m, n)`` -> ``(m, 2)``); :meth:`output`'s numbers."""
        q = np.ascontiguousarray(np.asarray(q, dtype=float).reshape(-1, self.n))
        y = np.empty((len(q), 2))
        self.lib.ivm_output_many(self._ptr(q), self._ptr(self._vec(p)), len(q), self._ptr(y))
        return y

    def points_many(self, q, p) -> dict[str, np.ndarray]:
        """:meth:`points` at each row of ``q``: ``(m, 2)`` arrays."""
        q = np.ascontiguousarray(np.asarray(q, dtype=float).reshape(-1, self.n))
        out = np.empty((len(q), 6))
        self.lib.ivm_points_many(self._ptr(q), self._ptr(self._vec(p)), len(q), self._ptr(out))
        return {"elbow": out[:, 0:2], "tip": out[:, 2:4], "rigid_tip": out[:, 4:6]}

    def output_dJ(self, q, qd, p) -> np.ndarray:
        out = np.empty(2)
        self.lib.ivm_output_dJ(self._ptr(self._vec(q)), self._ptr(self._vec(qd)), self._ptr(self._vec(p)), self._ptr(out))
        return out

    def points(self, q, p) -> dict[str, np.ndarray]:
        """Elbow, true endpoint and rigid endpoint positions."""
        out = np.empty(6)
        self.lib.ivm_points(self._ptr(self._vec(q)), self._ptr(self._vec(p)), self._ptr(out))
        return {"elbow": out[0:2], "tip": out[2:4], "rigid_tip": out[4:6]}

    def potential(self, q, p) -> float:
        out = np.empty(1)
        self.lib.ivm_potential(self._ptr(self._vec(q)), self._ptr(self._vec(p)), self._ptr(out))
        return float(out[0])

    def energy(self, q, qd, p) -> float:
        qd = self._vec(qd)
        return 0.5 * qd @ self.mass(q, p) @ qd + self.potential(q, p)

    @property
    def B(self) -> np.ndarray:
        B = np.zeros((self.n, 2))
        B[0, 0], B[0, 1], B[1, 1] = 1.0, -1.0, 1.0
        return B

    def accel(self, q, qd, u, p) -> np.ndarray:
        M = self.mass(q, p)
        return np.linalg.solve(M, self.forces(q, qd, p) + self.B @ np.asarray(u, float))

    def tip_deflections(self, q) -> np.ndarray:
        """Tip deflection of each link, ``d_k = sum Phi_ki delta_ki``, divided by L_k
        (multiply by the lengths for metres; see :meth:`tip_deflections_m`)."""
        from codegen.model.beam_modes import modal_integrals
        q = np.asarray(q)
        t1 = np.array(modal_integrals(self.n1).tip)
        t2 = np.array(modal_integrals(self.n2).tip)
        return np.stack([q[..., 2 : 2 + self.n1] @ t1, q[..., 2 + self.n1 :] @ t2], axis=-1)

    def tip_deflections_m(self, q, params) -> np.ndarray:
        """Tip deflection of each link in metres (``params``: this model's parameter vector, which starts
        with the link lengths L1, L2; see :func:`codegen.model.derive.param_names`)."""
        return self.tip_deflections(q) * np.asarray(params, dtype=float)[:2]

    def residual_deflection_m(self, q, q_rest, params) -> np.ndarray:
        """``max_k |d_k(q) - d_k(q_rest)|`` per sample, in metres: how far the links' tips are from their static
        deflection at ``q_rest``. The one definition of the residual every stage reports (design, verify, HIL)."""
        d = self.tip_deflections_m(q, params) - self.tip_deflections_m(q_rest, params)
        return np.max(np.abs(d), axis=-1)

    def peak_residual_deflection_m(self, q, q_rest, params) -> float:
        """The largest :meth:`residual_deflection_m` over the samples ``q`` (NaN for no samples)."""
        r = self.residual_deflection_m(q, q_rest, params)
        return float(np.max(r)) if r.size else float("nan")


def _strip_preprocessor(text: str) -> str:
    """cffi's cdef takes declarations only; drop comments and #-lines, keep #define constants."""
    out = []
    for line in text.splitlines():
        s = line.strip()
        if s.startswith("#define"):
            parts = s.split("/*")[0].split()
            if len(parts) == 3 and parts[2].lstrip("-").isdigit():
                out.append(f"#define {parts[1]} {parts[2]}")
            continue
        if s.startswith("#"):
            continue
        out.append(line.split("/*")[0] if "/*" in line and "*/" in line else line)
    return "\n".join(out)
