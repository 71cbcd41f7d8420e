"""Stage 0, shared plumbing: atomic output folders, data locations, cffi builds and their cache.

Modules:
  atomic     - write a folder completely or not at all
  resources  - the templates/ and firmware_c/ folders in a checkout or an installed copy
  cbuild     - cached cffi builds of generated C, sanitizer child runs, Cortex-M4 cross builds
  native     - the cached cffi build of the double-precision simulation kernel
"""
