"""Stage 0, shared plumbing: atomic output folders, data locations, cffi builds and their cache.

Modules:
  atomic     - write a folder completely or not at all
  resources  - the templates/ and firmware_c/ folders in a checkout or an installed copy
  cache      - the cache root and its inter-process lock
  cbuild     - the one cffi builder (generated C, test harnesses, the simulation kernel), sanitizer
               child runs, Cortex-M4 cross builds
"""
