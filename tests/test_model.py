"""Model checks of issue 2: SPD mass matrix, energy conservation, rigid limit, cantilever frequencies."""
import math

import pytest
from dataclasses import replace

import numpy as np

from codegen.model.beam_modes import cantilever_beta, modal_integrals
from codegen.model.params import ArmParams, LinkParams
from codegen.motion.path import ArcPath
from codegen.control.sim import MODE_ZERO_U, Run, simulate
from codegen.motion.trajectory import Quintic, Reference


def test_cantilever_roots():
    assert np.allclose(cantilever_beta(3), [1.8751, 4.6941, 7.8548], atol=1e-4)


def test_the_root_table_is_what_brents_method_finds_to_the_bit():
    from codegen.model.beam_modes import BETA_TABLE, _beta_roots
    n = len(BETA_TABLE)
    found = _beta_roots(n + 2)
    assert [float(v).hex() for v in found[:n]] == [v.hex() for v in BETA_TABLE]
    np.testing.assert_array_equal(cantilever_beta(n), found[:n])
    np.testing.assert_array_equal(cantilever_beta(n + 2), found)       # past the table: Brent's method
    for v in found:
        assert abs(1.0 / np.cosh(v) + np.cos(v)) < 1e-14


def test_shapes_orthonormal():
    m = modal_integrals(3)
    assert np.allclose(m.mass, np.eye(3), atol=1e-10)
    assert np.allclose(np.diag(m.stiff), np.array(m.beta) ** 4, rtol=1e-9)


def test_mass_matrix_spd_over_workspace(model, arm):
    rng = np.random.default_rng(1)
    p = arm.vector()
    for _ in range(300):
        q = np.concatenate([rng.uniform(-math.pi, math.pi, 2), rng.normal(0, 0.02, 6)])
        M = model.mass(q, p)
        assert np.allclose(M, M.T, rtol=0, atol=1e-12 * np.abs(M).max())
        assert np.linalg.eigvalsh(M).min() > 0


def test_energy_conserved_without_damping_and_inputs(model, arm):
    und = replace(arm, link1=replace(arm.link1, damping_ratio=(0.0,) * 3), link2=replace(arm.link2, damping_ratio=(0.0,) * 3))
    p = und.vector()
    # first modes deflected; the stiff third modes start at rest (RK4's (w h)^6 dissipation
    # acts on them, so they should hold little of the energy)
    q0 = np.array([-0.8, 0.2, 0.01, -0.0005, 0.0, 0.006, 0.0, 0.0])
    qd0 = np.array([0.5, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    dummy = Reference(Quintic(1.0, 1.0))
    run = Run(p, p, ArcPath(0.9, 0.0, 1.0), dummy, np.concatenate([q0, qd0]), mode=MODE_ZERO_U)
    dt = 6.25e-6
    res = simulate(model, [run], dt, int(5.0 / dt), decimate=16000)
    E = np.array([model.energy(x[:8], x[8:], p) for x in res.x[0]])
    E0 = E[0]
    scale = max(abs(E0), abs(0.5 * qd0 @ model.mass(q0, p) @ qd0))
    assert np.max(np.abs(E - E0)) / scale < 1e-7
    assert np.ptp(res.x[0, :, 0]) > 0.5   # it really moved


def _rigid_double_pendulum(q, qd, a: ArmParams):
    """Independent rigid model: uniform rods, point masses, absolute angles."""
    l1, l2 = a.link1.length_m, a.link2.length_m
    m1, m2 = a.link1.mass_kg, a.link2.mass_kg
    ma, mp, g = a.elbow_mass_kg, a.payload_mass_kg, a.gravity_mps2
    Jb, Ja, Jp, Jr = a.base_rotor_inertia_kgm2, a.elbow_inertia_kgm2, a.payload_inertia_kgm2, a.elbow_rotor_inertia_kgm2
    p1, p2 = q
    c = math.cos(p2 - p1)
    s = math.sin(p2 - p1)
    M11 = m1 * l1**2 / 3 + (m2 + ma + mp) * l1**2 + Jb + Jr
    M22 = m2 * l2**2 / 3 + mp * l2**2 + Ja + Jp + Jr
    M12 = (m2 * l2 / 2 + mp * l2) * l1 * c - Jr   # the geared elbow rotor turns with phi2 - phi1
    M = np.array([[M11, M12], [M12, M22]])
    h = (m2 * l2 / 2 + mp * l2) * l1 * s
    cor = np.array([h * qd[1] ** 2, -h * qd[0] ** 2])
    grav = -g * np.array([(m1 * l1 / 2 + (m2 + ma + mp) * l1) * math.cos(p1), (m2 * l2 / 2 + mp * l2) * math.cos(p2)])
    return M, cor + grav


def test_stiff_limit_matches_rigid_double_pendulum(model, arm):
    stiff = arm.scaled(stiffness=1e8)
    p = stiff.vector()
    rng = np.random.default_rng(2)
    for _ in range(20):
        qa = rng.uniform(-math.pi, math.pi, 2)
        qda = rng.normal(0, 2, 2)
        q = np.concatenate([qa, np.zeros(6)])
        qd = np.concatenate([qda, np.zeros(6)])
        M, F = model.mass(q, p), model.forces(q, qd, p)
        Mr, Fr = _rigid_double_pendulum(qa, qda, stiff)
        assert np.allclose(M[:2, :2], Mr, rtol=1e-12, atol=1e-12)
        assert np.allclose(F[:2], Fr, rtol=1e-10, atol=1e-10)
    # and in motion: joint accelerations of the stiff arm (modes statically condensed) approach the rigid ones
    q = np.array([0.3, 1.2] + [0.0] * 6)
    qd = np.array([0.4, -0.3] + [0.0] * 6)
    M, F = model.mass(q, p), model.forces(q, qd, p)
    Mr, Fr = _rigid_double_pendulum(q[:2], qd[:2], stiff)
    qdd_rigid = np.linalg.solve(Mr, Fr)
    # with delta = 0 and a rigid constraint on the modes: solve the joint rows with zero modal acceleration
    qdd_joint = np.linalg.solve(M[:2, :2], F[:2])
    assert np.allclose(qdd_joint, qdd_rigid, rtol=1e-10)


def test_single_cantilever_frequencies(model):
    # link 1 alone: no tip masses, a vanishing link 2, no gravity; joints clamped
    a = ArmParams(LinkParams(0.7, 0.9, 50.0, (0.0,) * 3), LinkParams(1e-3, 1e-9, 1e-3, (0.0,) * 3),
                  elbow_mass_kg=0.0, elbow_inertia_kgm2=0.0, base_rotor_inertia_kgm2=0.0,
                  payload_mass_kg=0.0, payload_inertia_kgm2=0.0, gravity_mps2=0.0)
    p = a.vector()
    q = np.zeros(8)
    from codegen.model.statics import force_jacobians
    K, _ = force_jacobians(model, q, np.zeros(8), p)
    M = model.mass(q, p)
    z = slice(2, 5)
    w2 = np.sort(np.linalg.eigvals(np.linalg.solve(M[z, z], -K[z, z])).real)
    beta = (w2 * a.link1.mass_kg * a.link1.length_m**3 / a.link1.EI_Nm2) ** 0.25
    assert np.allclose(beta, [1.8751, 4.6941, 7.8548], atol=2e-4)


def test_derivation_is_cached(model):
    from codegen.model.arm import _symbolic_path
    assert _symbolic_path(3, 3).exists()


def test_a_cache_pickle_that_no_longer_loads_is_rebuilt(tmp_path, monkeypatch):
    """A pickle from an older invctl (its classes moved: the 3+3 derivation of before the stage packages
    referenced codegen.derive) is a cache miss, not a ModuleNotFoundError."""
    import pickle
    from codegen.common import cache
    monkeypatch.setenv("INVCTL_CACHE_DIR", str(tmp_path))
    # a pickle of a class in a module that does not exist any more
    (tmp_path / "x.pkl").write_bytes(b"cgone_module\nThing\n.")   # protocol 0: GLOBAL gone_module.Thing
    with pytest.raises(ModuleNotFoundError):
        pickle.loads((tmp_path / "x.pkl").read_bytes())
    assert cache.cached_pickle("x.pkl", lambda: {"rebuilt": True}) == {"rebuilt": True}
    assert cache.cached_pickle("x.pkl", lambda: {"rebuilt": False}) == {"rebuilt": True}   # now cached


@pytest.mark.parametrize("modes", [(3, 3), (2, 2)])
def test_kernel_forces_equal_the_expanded_derivation(modes):
    """The simulator prints F with its Coriolis terms in Christoffel form (F_kernel, CSE'd with M);
    the fixed-point law takes the expanded F.  Both must be one function (3+3 and the 2+2 of test_modes_2x2): compared at random
    states, parameters and rates, the kernel's ivm_forces and ivm_mass_forces against the expanded
    sympy expressions evaluated in float64."""
    import sympy as sp
    from codegen.model.arm import ArmModel, symbolic_arm
    sym = symbolic_arm(*modes)
    model = ArmModel.get(*modes)
    f_expanded = sp.lambdify([sym.q, sym.qd, sym.params], list(sym.F), "numpy")
    n = len(sym.q)
    rng = np.random.default_rng(sum(modes))
    for _ in range(20):
        p = rng.uniform(0.2, 2.0, len(sym.params))    # a function identity: any parameters
        q = np.concatenate([rng.uniform(-math.pi, math.pi, 2), rng.normal(0, 0.02, n - 2)])
        qd = rng.normal(0, 3.0, n)
        want = np.array(f_expanded(q, qd, p), dtype=float)
        got = model.forces(q, qd, p)
        scale = np.abs(want).max()
        assert np.allclose(got, want, rtol=0, atol=1e-12 * scale), (q, qd)
        M, F = np.zeros(n * n), np.zeros(n)
        model.lib.ivm_mass_forces(model._ptr(q), model._ptr(qd), model._ptr(p), model._ptr(M), model._ptr(F))
        assert np.array_equal(F, got)
        mass = model.mass(q, p)   # printed on its own (another CSE): equal to round-off
        assert np.allclose(M.reshape(n, n), mass, rtol=0, atol=1e-13 * np.abs(mass).max())


def test_batched_output_and_points_are_the_pointwise_functions(model, arm):
    """ivm_output_many / ivm_points_many (the metrics over whole trajectories) give ivm_output's
    and ivm_points' numbers bit for bit, and take no rows too."""
    rng = np.random.default_rng(5)
    p = arm.vector()
    Q = np.concatenate([rng.uniform(-math.pi, math.pi, (40, 2)), rng.normal(0, 0.02, (40, 6))], axis=1)
    y = model.output_many(Q, p)
    pts = model.points_many(Q, p)
    for i, q in enumerate(Q):
        assert np.array_equal(y[i], model.output(q, p)[0])
        one = model.points(q, p)
        for k in ("elbow", "tip", "rigid_tip"):
            assert np.array_equal(pts[k][i], one[k])
    assert model.output_many(Q[:0], p).shape == (0, 2) and model.points_many(Q[:0], p)["tip"].shape == (0, 2)
