"""Shared mathematics of the compiled forms: a vectorisable sine and cosine.

Components call :func:`sincos` instead of ``math.cos``/``math.sin`` in their compiled forms:
LLVM cannot vectorise a loop over robots that calls libm (numba has vector versions only with
Intel's SVML, which the llvmlite wheels are not built for), and this polynomial is a plain
function of its argument. It agrees with libm within 1.2e-16 for |a| < 1.6e6, so a compiled
form and its numpy form (which uses libm through numpy) agree to ~1e-15 relative, not bit for
bit. Beyond :data:`SINCOS_MAX` it takes libm's values.
"""

from __future__ import annotations

import math

import numpy as np

from nonholo.kernels.jit import kernel

__all__ = ["SINCOS_MAX", "sincos"]

# Sun's fdlibm (FreeBSD k_sin.c, k_cos.c, e_rem_pio2.c): a Cody-Waite reduction by pi/2 and
# the minimax polynomials on [-pi/4, pi/4], with the reduced argument's low word dropped. A
# plain function of its argument, so LLVM vectorises the loops that call it, which it cannot
# do with libm's sin and cos (numba has vector versions only with Intel's SVML, which the
# llvmlite wheels are not built for).
_TWO_OVER_PI = 6.36619772367581382433e-01
_PIO2_HI = 1.57079632673412561417e00  # the first 33 bits of pi/2: n * _PIO2_HI is exact
_PIO2_LO = 6.07710050650619224932e-11  # pi/2 - _PIO2_HI
_S1, _S2, _S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04
_S4, _S5, _S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10
_C1, _C2, _C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05
_C4, _C5, _C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11

#: Largest |a| (rad) for which :func:`sincos` takes its own polynomial: the reduction is exact
#: up to 2**20 quarter turns (1.6e6 rad); above, libm's sine and cosine.
SINCOS_MAX = 1e6


@kernel
def sincos(a):
    """``(cos a, sin a)`` within 1.2e-16 of libm for ``|a| < 1.6e6``; nan for a nan or an inf.

    Beyond :data:`SINCOS_MAX` libm's (the two-constant reduction is no longer exact there).
    """
    if abs(a) > SINCOS_MAX:
        return math.cos(a), math.sin(a)
    n = np.rint(a * _TWO_OVER_PI)  # a = n pi/2 + r, |r| <= pi/4
    r = (a - n * _PIO2_HI) - n * _PIO2_LO
    z = r * r
    w = z * z
    sin_r = r + z * r * (_S1 + z * (_S2 + z * (_S3 + z * _S4) + z * w * (_S5 + z * _S6)))
    poly = z * (_C1 + z * (_C2 + z * _C3)) + w * w * (_C4 + z * (_C5 + z * _C6))
    hz = 0.5 * z
    t = 1.0 - hz
    cos_r = t + (((1.0 - t) - hz) + z * poly)
    # quarter turn n mod 4 from the float, which stays nan for a nan (an int would not)
    quarter = n - 4.0 * math.floor(n * 0.25)
    odd = (quarter == 1.0) | (quarter == 3.0)
    c = sin_r if odd else cos_r
    s = cos_r if odd else sin_r
    c = -c if (quarter == 1.0) | (quarter == 2.0) else c
    s = -s if quarter >= 2.0 else s
    return c, s
