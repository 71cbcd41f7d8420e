"""The version of design.json's layout: written by the pipeline, checked by every reader.

Bump it when a field downstream reads (``codegen.ctrlgen.spec.load_spec``: model, move, control,
harmonics, robust.harmonics, residual, torque_envelope_nm, config.move) changes name, unit or meaning;
a reader then refuses an older design by name instead of misreading it.
"""
DESIGN_SCHEMA_VERSION = 1
