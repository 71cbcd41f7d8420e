"""Stage 1, motion: the controlled point's path and the move along it.

Modules:
  path        - the arc P(p), rigid inverse kinematics
  trajectory  - quintic w_A, invariant harmonics w_I (eq. 13-19), ZV/ZVD/EI shapers
"""
