"""Numba intrinsics of the generated loops (imported only by them, after numba is).

:func:`table` views a chunk's flat table as (rows, width) through ``numba.carray`` with a
constant shape: its strides are then constants of the compiled code, and LLVM can prove that
two rows never overlap. ``ndarray.reshape`` computes the strides in a C helper that LLVM cannot
see through, so it must check every pair of rows at run time, and with the dozens of rows of a
closed loop it gives up vectorising ("too many memory checks needed").
"""

from __future__ import annotations

from typing import Any

import numba
from numba import types
from numba.extending import intrinsic

__all__ = ["data_pointer"]


@intrinsic
def data_pointer(typingctx: Any, arr: Any) -> Any:
    """The data pointer of an array, as ``numba.carray`` takes it."""
    sig = types.CPointer(arr.dtype)(arr)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        return ary.data

    return sig, codegen


del numba
