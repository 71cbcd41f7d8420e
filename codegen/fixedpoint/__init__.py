"""Generic fixed-point machinery: IR, range analysis, C/float printers, bit-exact evaluators.

Modules:
  fxmodel     - Python/numpy replicas of the C primitives in firmware_c/runtime/ivc_fixmath.h
  trig_table  - deterministic generator of the sine table ivc_trig_table.c (generated for every build)
  ir          - SSA straight-line program and the node handles used to build it
  builder     - ProgramBuilder: sympy -> IR (cse), solve_spd / solve_2x2 macros
  formats     - Formats and ValueInfo: the Q format of every value (the core type)
  ranges      - float64 range analysis and Q-format assignment
  evaluate    - float64 and bit-exact integer evaluators of a program
  cprint      - fixed-point and float32 C printers
  render      - Jinja2 rendering of printed programs into a C function
"""
