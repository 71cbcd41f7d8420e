"""Stage 2, the arm model: M(x) xdd = F(x, xd) + B u (eq. 20-22) and the simulation kernel.

Modules:
  beam_modes     - Euler-Bernoulli assumed modes of a clamped beam with tip mass
  derive         - the sympy derivation of mass matrix, forces and input map
  params         - link, actuator and payload parameters
  csource        - sympy -> C for the kernel
  arm            - ArmModel: the compiled model (forces, mass matrix, batch simulation)
  statics        - static equilibria, force Jacobians
  zero_dynamics  - the zero dynamics of the output-parametrized system and their stability
  csim/          - the C closed-loop simulation kernel
"""
