"""The input-output linearizing law: eq. (28) and the reduced form of eq. (12).

Both take the measured state ``(q, qd)`` and a desired output acceleration; the
output-space PD (``kp``, ``kd``) closes the loop on the controlled point's error
against ``P(p(t))`` and contributes nothing on the path with exact state. These
NumPy versions are the reference; the simulation kernel has the same law in C
(``ivm_law``) and the tests hold them equal.
"""
from __future__ import annotations

import numpy as np

from codegen.model.arm import ArmModel
from codegen.motion.path import ArcPath


def desired_output_accel(model: ArmModel, q, qd, pc, path: ArcPath, ref, gains) -> np.ndarray:
    """``P' p'' + P'' p'^2 + kd (P' p' - J qd) + kp (P - y)``."""
    p, pd, pdd = ref
    P, dP, ddP = path.eval(p)
    y, J = model.output(q, pc)
    return dP * pdd + ddP * pd**2 + gains[1] * (dP * pd - J @ qd) + gains[0] * (P - y)


def _terms(model: ArmModel, q, qd, pc, path: ArcPath, ref, gains):
    """``M, F, J, Jdot qd`` at the measured state and the desired output acceleration."""
    q, qd = np.asarray(q, float), np.asarray(qd, float)
    _, J = model.output(q, pc)
    return (model.mass(q, pc), model.forces(q, qd, pc), J, model.output_dJ(q, qd, pc),
            desired_output_accel(model, q, qd, pc, path, ref, gains))


def law_eq28(model: ArmModel, q, qd, pc, path: ArcPath, ref, gains=(0.0, 0.0)) -> np.ndarray:
    """``u = (J M^-1 B)^-1 (ydd_des - J M^-1 F - Jdot qd)``."""
    M, F, J, dJ, a = _terms(model, q, qd, pc, path, ref, gains)
    MiB = np.linalg.solve(M, model.B)
    MiF = np.linalg.solve(M, F)
    return np.linalg.solve(J @ MiB, a - J @ MiF - dJ)


def law_eq12(model: ArmModel, q, qd, pc, path: ArcPath, ref, gains=(0.0, 0.0)) -> np.ndarray:
    """The reduced form: partition ``q = (q_a, q_z)``, eliminate ``q_z'' `` (eq. 10-12).

    With ``y = f(q_a, q_z)``: ``q_a'' = J_y y'' + J_z q_z'' + S`` where ``J_y = f_a^-1``,
    ``J_z = -f_a^-1 f_z``, ``S = -f_a^-1 (Jdot qd)``; the path acceleration
    ``J_p p'' + T`` is replaced by the desired output acceleration (equal on the path).
    """
    M, F, J, dJ, ydd = _terms(model, q, qd, pc, path, ref, gains)
    a = slice(0, 2)
    z = slice(2, model.n)
    B = model.B
    Ba, Bz = B[a], B[z]
    fa, fz = J[:, a], J[:, z]
    Jy = np.linalg.inv(fa)
    Jz = -Jy @ fz
    S = -Jy @ dJ
    Maa, Maz, Mza, Mzz = M[a, a], M[a, z], M[z, a], M[z, z]
    Ba_inv = np.linalg.inv(Ba)
    # eq. (10)-(11) with the output acceleration as the new input (J_p p'' + T -> ydd)
    Maa_ = Maa @ Jy
    Maz_ = Maz + Maa @ Jz
    Mza_ = (Mza - Bz @ Ba_inv @ Maa) @ Jy
    Mzz_ = Mzz + Mza @ Jz - Bz @ Ba_inv @ (Maz + Maa @ Jz)
    Fa_ = F[a] - Maa @ S
    Fz_ = F[z] - Mza @ S - Bz @ Ba_inv @ (F[a] - Maa @ S)
    # eq. (12)
    X = np.linalg.solve(Mzz_, np.column_stack([Mza_, Fz_]))
    return Ba_inv @ ((Maa_ - Maz_ @ X[:, :2]) @ ydd + Maz_ @ X[:, 2] - Fa_)


def kernel_law(model: ArmModel, q, qd, pc, path: ArcPath, ref, gains=(0.0, 0.0)) -> np.ndarray:
    """The C kernel's law (what the simulations use)."""
    ffi, lib = model.ffi, model.lib
    vals = [np.ascontiguousarray(v, float) for v in (q, qd, pc, path.coefficients(), ref, gains)]
    u = np.empty(2)
    ptrs = [ffi.cast("double *", ffi.from_buffer(v)) for v in vals + [u]]
    if not lib.ivm_law(*ptrs):
        raise RuntimeError("control law failed: mass matrix not positive definite or output Jacobian singular")
    return u
