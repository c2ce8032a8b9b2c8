"""Compiled forms of nonholo's components and the one composer of their closed loops.

See :mod:`nonholo.kernels.builder` for the protocol a component follows, and
:mod:`nonholo.kernels.compose` for the loop.
"""

from nonholo.kernels.builder import Builder, compiled_method
from nonholo.kernels.jit import cache_dir, ensure_compiled, kernel

__all__ = ["Builder", "cache_dir", "compiled_method", "ensure_compiled", "kernel"]
