"""The arrival criterion the design's automatic servo bandwidth is chosen against and verify's mismatch
grid and ``--plant`` pass on: the controlled point within END_ERROR_BOUND_M [m] of the path's end from
SETTLE_S [s] after arrival on. A module of its own so that the HIL's plant process (through
codegen.ctrlgen.plants) gets these two numbers without importing the design problem."""

END_ERROR_BOUND_M = 1e-4
SETTLE_S = 1.0
