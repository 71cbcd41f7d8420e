"""Zero-order-hold plant: the C simulation kernel's RK4 with a torque held over one control tick."""
from __future__ import annotations

import numpy as np

from codegen.model.arm import ArmModel
from codegen.control.sim import MODE_FIXED_U


class ZohPlant:
    """Integrates the plant over one tick of ``1/rate_hz`` with ``substeps`` RK4 steps at fixed u.

    The kernel's RK4 needs ~0.25 ms steps for the beams' higher modes (1 ms is unstable),
    so each control tick is split into substeps while the torque stays constant (ZOH).

    ``params`` of shape ``(B, n_params)`` makes a batch of ``B`` plants stepped in one kernel call
    (:meth:`step_many`); every plant of a batch is integrated on its own (the kernel's batch
    elements are independent), so a plant's trajectory is the same in a batch as alone.
    """

    def __init__(self, model: ArmModel, params: np.ndarray, rate_hz: float, substeps: int = 4, lanes: bool = True):
        self.model, self.ffi, self.lib = model, model.ffi, model.lib
        n = model.n
        pp = np.atleast_2d(np.asarray(params, float))
        self.batch = b = pp.shape[0]
        self.n_steps = substeps
        self.dt = 1.0 / rate_hz / substeps
        self._pp = np.ascontiguousarray(pp)
        self._zero_path = np.zeros((b, 4))
        self._gains = np.zeros((b, 2))
        self._ref = np.zeros(b * substeps * 9)
        self._x0 = np.zeros((b, 2 * n))
        self._u = np.zeros((b, 2))
        self._out = np.zeros((b, 2 * n + 2))
        self._xf = np.zeros((b, 2 * n))
        self._status = np.zeros(b, dtype=np.int32)
        ffi = self.ffi
        ptr = lambda a: ffi.cast("double *", ffi.from_buffer(a))  # noqa: E731
        s = ffi.new("ivm_sim_t *")
        s.batch, s.n_steps, s.dt, s.mode = b, substeps, self.dt, MODE_FIXED_U
        s.decimate, s.n_rec = substeps, 1
        s.no_lanes = 0 if lanes else 1     # the batch on the CPU's vector lanes (same bits; False: one by one)
        s.x0, s.plant_params, s.ctrl_params = ptr(self._x0), ptr(self._pp), ptr(self._pp)
        s.path, s.gains, s.ref = ptr(self._zero_path), ptr(self._gains), ptr(self._ref)
        s.u_fixed, s.out, s.x_final = ptr(self._u), ptr(self._out), ptr(self._xf)
        self._s = s
        self._status_ptr = ffi.cast("int *", ffi.from_buffer(self._status))

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """State after one control tick from ``x`` under constant torque ``u`` (a batch of one)."""
        if self.batch != 1:
            raise ValueError(f"step() steps a batch of one; this plant holds {self.batch} (use step_many)")
        # the HIL plant's tick: no batch arrays built (each numpy call counts inside User-Mode Linux)
        self._x0[0] = x
        self._u[0] = u
        self.lib.ivm_simulate(self._s, self._status_ptr)
        if self._status[0] < 0:
            raise RuntimeError("plant simulation failed (non-finite state or singular mass matrix)")
        return self._xf[0].copy()

    def step_many(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(B, 2n)`` states after one tick from ``x`` under ``u`` ``(B, 2)``, and per plant whether its
        integration succeeded (a failed plant's state is not meaningful)."""
        self._x0[:] = x
        self._u[:] = u
        self.lib.ivm_simulate(self._s, self._status_ptr)
        return self._xf.copy(), self._status >= 0
