"""invctl: invariant harmonic control of flexible robot arms.

The package is called ``codegen`` (fixed by the project's design card); the
console script is ``invctl``.
"""
__version__ = "0.1.0"
