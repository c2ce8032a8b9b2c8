"""Shared mathematics of the compiled forms: a vectorisable sine and cosine, exp and tanh.

Components call :func:`sincos` instead of ``math.cos``/``math.sin`` in their compiled forms:
LLVM cannot vectorise a loop over robots that calls libm (numba has vector versions only with
Intel's SVML, which the llvmlite wheels are not built for), and this polynomial is a plain
function of its argument. It agrees with libm within 1.2e-16 for |a| < :data:`SINCOS_MAX`
(8e8 rad), so a compiled form and its numpy form (which uses libm through numpy) agree to
~1e-15 relative, not bit for bit. :func:`exp` is fdlibm's exponential (within 1 ulp of numpy's
for every normal result), and :func:`tanh` a branch-free hyperbolic tangent within 3 ulp of
numpy's, for the same reason.
"""

from __future__ import annotations

import math

import numpy as np

from nonholo.kernels.jit import kernel

__all__ = ["SINCOS_MAX", "exp", "sincos", "tanh"]

# Sun's fdlibm (FreeBSD k_sin.c, k_cos.c, e_rem_pio2.c): a Cody-Waite reduction by pi/2 and
# the minimax polynomials on [-pi/4, pi/4], with the reduced argument's low word dropped. A
# plain function of its argument, so LLVM vectorises the loops that call it, which it cannot
# do with libm's sin and cos (numba has vector versions only with Intel's SVML, which the
# llvmlite wheels are not built for).
_TWO_OVER_PI = 6.36619772367581382433e-01
# pi/2 in three parts, the first two of 24 bits: n * _PIO2_1 and n * _PIO2_2 are exact for
# |n| < 2**29, so the reduction is accurate to an ulp of r up to |a| ~ 8e8 rad.
_PIO2_1 = 1.5707963705062866
_PIO2_2 = -4.371138828673793e-08
_PIO2_3 = -1.7151244994428829e-15
_S1, _S2, _S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04
_S4, _S5, _S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10
_C1, _C2, _C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05
_C4, _C5, _C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11

#: Largest |a| (rad) for which :func:`sincos` is within 1.2e-16 of libm: 2**29 quarter turns
#: (8.4e8 rad, 1.3e8 turns of a heading). There is no branch to libm beyond it: a call in the
#: loop over robots, even one never taken, stops LLVM vectorising that loop.
SINCOS_MAX = 8e8


@kernel
def sincos(a):
    """``(cos a, sin a)`` within 1.2e-16 of libm for ``|a| <`` :data:`SINCOS_MAX`; nan for a
    nan or an inf."""
    n = np.rint(a * _TWO_OVER_PI)  # a = n pi/2 + r, |r| <= pi/4
    r = ((a - n * _PIO2_1) - n * _PIO2_2) - n * _PIO2_3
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


# Sun's fdlibm e_exp.c: exp(x) = 2**k exp(r), x = k ln2 + r, |r| <= ln2 / 2, with exp(r) from
# a rational form of a degree-10 minimax polynomial (error < 1 ulp).
_INV_LN2 = 1.44269504088896338700e00
_LN2_HI = 6.93147180369123816490e-01  # its low 32 bits are zero: k * _LN2_HI is exact
_LN2_LO = 1.90821492927058770002e-10
_P1, _P2, _P3 = 1.66666666666666019037e-01, -2.77777777770155933842e-03, 6.61375632143793436117e-05
_P4, _P5 = -1.65339022054652515390e-06, 4.13813679705723846039e-08
_EXP_OVER = 7.09782712893383973096e02  # exp(x) = inf above it
_EXP_UNDER = -7.45133219101941108420e02  # and 0 below it
#: 2**m for m = -550 .. 550: 2**k is 2**(k // 2) 2**(k - k // 2), two exact factors even
#: where 2**k itself is subnormal or overflows. A table, not the exponent's bits: numba's
#: scalar ``view`` (a bit cast) stops LLVM vectorising the loops that inline it, a gather does not.
_POW2 = np.ldexp(1.0, np.arange(-550, 551))


@kernel
def exp(x):
    """``exp(x)``, within 1 ulp of numpy's for a normal result; 0, inf and nan as numpy's.

    A plain function of its argument (no libm call), so that loops over robots that call it
    vectorise. Results below the smallest normal number (x < -708.4) are rounded once more
    (to the subnormal's spacing).
    """
    kf = np.rint(x * _INV_LN2)  # ternaries, not min/max: LLVM turns them into selects
    kf = kf if kf < 1100.0 else 1100.0
    kf = kf if kf > -1100.0 else -1100.0  # a nan stays 1100 here; it is returned below
    hi = x - kf * _LN2_HI
    lo = kf * _LN2_LO
    r = hi - lo
    t = r * r
    c = r - t * (_P1 + t * (_P2 + t * (_P3 + t * (_P4 + t * _P5))))
    y = 1.0 - ((lo - (r * c) / (2.0 - c)) - hi)
    k = np.int64(kf)
    k1 = k >> 1
    y = y * _POW2[k1 + 550] * _POW2[k - k1 + 550]
    y = y if x < _EXP_OVER else np.inf
    y = y if x > _EXP_UNDER else 0.0
    return y if x == x else x


# tanh(x) = sign(x) (1 - 2 / (exp(2|x|) + 1)) for |x| >= _TANH_SMALL, and its Taylor series
# to x**31 below (the next term is < 2e-19 of the sum at 0.4). exp(2|x|) with 2|x| < 38.2, so
# 2**k (0 <= k <= 56) is a product of six selected powers of two, exact, and exp(r) on
# |r| <= ln2 / 2 its Taylor polynomial to r**13 (the rest < 4e-18): no table and no
# division but the last, so a loop over robots that calls it vectorises (libm's tanh does not,
# and its fast path for large |x| is what a saturated Coulomb smoothing mostly takes).
_TANH_SMALL = 0.4
_TANH_ONE = 19.1  # tanh(x) rounds to 1 from x = 19.06 on
_E2, _E3, _E4, _E5 = 1.0 / 2.0, 1.0 / 6.0, 1.0 / 24.0, 1.0 / 120.0
_E6, _E7, _E8, _E9 = 1.0 / 720.0, 1.0 / 5040.0, 1.0 / 40320.0, 1.0 / 362880.0
_E10, _E11, _E12, _E13 = 1.0 / 3628800.0, 1.0 / 39916800.0, 1.0 / 479001600.0, 1.0 / 6227020800.0
# the series' coefficients of x**3, x**5, ..., x**31: 2**2n (2**2n - 1) B_2n / (2n)!
_U0, _U1, _U2 = -0.3333333333333333, 0.13333333333333333, -0.05396825396825397
_U3, _U4, _U5 = 0.021869488536155203, -0.008863235529902197, 0.003592128036572481
_U6 = -0.0014558343870513183
_U7, _U8, _U9 = 0.000590027440945586, -0.00023912911424355248, 9.691537956929451e-05
_U10, _U11, _U12 = -3.927832388331683e-05, 1.5918905069328964e-05, -6.451689215655431e-06
_U13, _U14 = 2.6147711512907546e-06, -1.0597268320104654e-06


@kernel
def tanh(x):
    """``tanh(x)`` within 3 ulp of numpy's; +-0, +-1 at +-inf and nan as numpy's.

    A plain function of its argument (no libm call, no table), so that loops over robots
    that call it vectorise (both branches computed, one selected). One robot's loop takes
    the branch: a saturated argument (``|x| >= 19.1``, the Coulomb smoothing's usual case)
    costs a comparison, as in libm.
    """
    a = abs(x)
    y = 1.0  # and nan for a nan, returned below
    if a < _TANH_ONE:
        x2 = 2.0 * a
        kf = np.rint(x2 * _INV_LN2)  # 0 <= k <= 56
        r = (x2 - kf * _LN2_HI) - kf * _LN2_LO
        r2 = r * r
        r4 = r2 * r2
        q0 = (1.0 + r) + (_E2 + _E3 * r) * r2
        q1 = (_E4 + _E5 * r) + (_E6 + _E7 * r) * r2
        q2 = (_E8 + _E9 * r) + (_E10 + _E11 * r) * r2
        q3 = _E12 + _E13 * r
        e = (q0 + q1 * r4) + (q2 + q3 * r4) * (r4 * r4)
        k = np.int64(kf)
        e = e * (2.0 if k & 1 else 1.0) * (4.0 if k & 2 else 1.0) * (16.0 if k & 4 else 1.0)
        e = e * (256.0 if k & 8 else 1.0) * (65536.0 if k & 16 else 1.0)
        e = e * (4294967296.0 if k & 32 else 1.0)
        big = 1.0 - 2.0 / (e + 1.0)
        z = a * a
        z2 = z * z
        z4 = z2 * z2
        w0 = (_U0 + _U1 * z) + (_U2 + _U3 * z) * z2
        w1 = (_U4 + _U5 * z) + (_U6 + _U7 * z) * z2
        w2 = (_U8 + _U9 * z) + (_U10 + _U11 * z) * z2
        w3 = (_U12 + _U13 * z) + _U14 * z2
        small = a + a * z * ((w0 + w1 * z4) + (w2 + w3 * z4) * (z4 * z4))
        y = small if a < _TANH_SMALL else big
    y = math.copysign(y, x)
    return y if x == x else x
