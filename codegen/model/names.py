"""Names and versions of the arm model that need no sympy: the parameter vector's order, the
generalized coordinates, the derivation's version (part of every cache key). The HIL's plant
process reads these; importing them must not import the derivation (sympy takes seconds to load
inside User-Mode Linux)."""
from __future__ import annotations

#: Bump when the derivation changes: it is part of the cache key.
DERIVATION_VERSION = 5   # 5: SymbolicArm.F_kernel (Christoffel-form F for the simulator)
#: Bump when the printed simulator kernel changes (its cache file's name): 2 adds the lane-vector mass_forces.
KERNEL_SOURCE_VERSION = 2

#: Physical parameters entering the symbolic model, in the order of the parameter vector.
SCALAR_PARAMS = (
    "L1", "L2",          # link lengths [m]
    "m1", "m2",          # link masses [kg] (uniform beams)
    "EI1", "EI2",        # bending stiffness [N m^2]
    "m_a", "J_a",        # elbow actuator mass [kg] and inertia about the elbow [kg m^2]
    "J_b",               # base actuator rotor inertia, reflected through its gear [kg m^2]
    "J_r",               # elbow actuator rotor inertia reflected through its gear [kg m^2] (turns with phi2 - phi1)
    "m_p", "J_p",        # payload mass [kg] and inertia [kg m^2]
    "g",                 # gravity [m/s^2]
    "lam",               # output parameter lambda in [0, 1]
)


def param_names(n1: int, n2: int) -> tuple[str, ...]:
    """Names of the parameter vector: scalars, then the modal damping coefficients."""
    return SCALAR_PARAMS + tuple(f"c1_{i + 1}" for i in range(n1)) + tuple(
        f"c2_{i + 1}" for i in range(n2)
    )


def coord_names(n1: int, n2: int) -> tuple[str, ...]:
    return ("phi1", "phi2") + tuple(f"d1{i + 1}" for i in range(n1)) + tuple(
        f"d2{i + 1}" for i in range(n2)
    )
