"""Stage 4, design: from a configuration to a designed, evaluated move.

Modules:
  config          - [sections] of the TOML configuration, validated by field name
  problem         - the design problem: model, path, plants, references, metrics, method runs
  natural_motion  - PSD of the residual vibration (sec. 2.3, 3.3.1)
  optimize        - harmonic amplitudes (eq. 30)
  robust          - amplitudes against a set of plant models (minimax LP, exchange)
  frontier        - the move-time sweep
  calibrate       - the links' EI scaled to a target natural-motion frequency
  pipeline        - design(config) -> DesignResult (design.json)
  schema          - design.json's schema_version
"""
