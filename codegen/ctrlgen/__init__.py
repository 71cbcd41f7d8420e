"""Controller generation (issue 3): design.json -> fixed-point (or float32) C, and its verification.

Modules:
  spec       - read and validate design.json into a DesignSpec (numbers only, no re-design)
  reference  - integer reference generator p, pdot, pddot per tick (tables + bit-exact Python model)
  law        - eq. (28) lowered into the fixed-point IR, range analysis over the move's envelope
  emit       - render the C sources from templates/ (byte-identical for identical input)
  plant      - zero-order-hold plant stepping on the simulation kernel
  verify     - cffi builds, bit-exact / accuracy / closed-loop checks -> verify.json
"""
