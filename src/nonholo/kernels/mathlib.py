"""Shared mathematics of the compiled forms: a vectorisable sine and cosine, exp and tanh.

Components call :func:`sincos` instead of ``math.cos``/``math.sin`` in their compiled forms:
LLVM cannot vectorise a loop over robots that calls libm (numba has vector versions only with
Intel's SVML, which the llvmlite wheels are not built for), and this polynomial is a plain
function of its argument. It agrees with libm within 1.2e-16 for |a| < :data:`SINCOS_MAX`
(8e8 rad), so a compiled form and its numpy form (which uses libm through numpy) agree to
~1e-15 relative, not bit for bit. :func:`exp` is fdlibm's exponential (within 1 ulp of numpy's
for every normal result), and :func:`tanh` a hyperbolic tangent within 3.5 ulp of numpy's
(computed for every argument and selected, but one branch for a saturated one), for the same
reason.
"""

from __future__ import annotations

import math

import numpy as np

from nonholo.kernels.jit import kernel

__all__ = [
    "HYPOT_MAX",
    "HYPOT_MIN",
    "SINCOS_MAX",
    "WRAP_MAX",
    "atan2",
    "exp",
    "hypot",
    "sincos",
    "tanh",
    "wrap_pi",
]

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
# to x**31 below (Abramowitz & Stegun 4.5.64; the next term is < 2e-19 of the sum at 0.4).
# exp(2|x|) with 2|x| < 38.2, so 2**k (0 <= k <= 55) is a product of six selected powers of
# two, exact, and exp(r) on |r| <= ln2 / 2 its Taylor polynomial to r**13 (the rest < 5e-18): no table and no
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
    """``tanh(x)`` within 3.5 ulp of numpy's; +-0, +-1 at +-inf and nan as numpy's.

    A plain function of its argument (no libm call, no table), so that loops over robots
    that call it vectorise (both branches computed, one selected). One robot's loop takes
    the branch: a saturated argument (``|x| >= 19.1``, the Coulomb smoothing's usual case)
    costs a comparison, as in libm.
    """
    a = abs(x)
    y = 1.0  # and nan for a nan, returned below
    if a < _TANH_ONE:
        x2 = 2.0 * a
        kf = np.rint(x2 * _INV_LN2)  # 0 <= k <= 55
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


# ---------------------------------------------------------------------- atan2, hypot, wrap
# Branch-free two-argument arctangent, hypotenuse and angle wrapping: the compiled posture laws
# (controllers/polar.py) called libm's atan2 and hypot and a floored modulo (libm's fmod) at
# every stage, which kept their loop over robots scalar. Each case below is a select, not a
# branch, and there is no call (``abs`` and ``math.copysign`` are LLVM intrinsics).

# Sun's fdlibm s_atan.c: atan(x) = atan(c) + atan((x - c)/(1 + c x)) for the breakpoints
# c = 1/2, 1, 3/2, inf (there -atan(1/x)), with atan(c) in two parts, and a degree-22 odd
# minimax polynomial on |t| < 7/16 (error < 1 ulp).
_ATAN_HI = (4.63647609000806093515e-01, 7.85398163397448278999e-01, 9.82793723247329054082e-01)
_ATAN_HI3 = 1.57079632679489655800e00  # atan(inf), high part
_ATAN_LO = (2.26987774529616870924e-17, 3.06161699786838301793e-17, 1.39033110312309984516e-17)
_ATAN_LO3 = 6.12323399573676603587e-17
_AT0, _AT1, _AT2 = (
    3.33333333333329318027e-01,
    -1.99999999998764832476e-01,
    1.42857142725034663711e-01,
)
_AT3, _AT4, _AT5 = (
    -1.11111104054623557880e-01,
    9.09088713343650656196e-02,
    -7.69187620504482999495e-02,
)
_AT6, _AT7, _AT8 = (
    6.66107313738753120669e-02,
    -5.83357013379057348645e-02,
    4.97687799461593236017e-02,
)
_AT9, _AT10 = -3.65315727442169155270e-02, 1.62858201153657823623e-02
# e_atan2.c's constants: pi/4, pi/2, pi and pi's low part (pi = _PI + _PI_LO to 2**-106)
_PI_O_4 = 7.8539816339744827900e-01
_PI_O_2 = 1.5707963267948965580e00
_PI = 3.1415926535897931160e00
_PI_LO = 1.2246467991473531772e-16


@kernel
def _atan_nonneg(x):
    """fdlibm's ``atan(x)`` for ``x >= 0`` (or inf, or nan), with its reduction as selects."""
    # one division for every reduction: t = num / den (s_atan.c's five argument ranges)
    small = x < 0.4375
    r0 = x < 0.6875
    r1 = x < 1.1875
    r2 = x < 2.4375
    num = -1.0 if not r2 else (x - 1.5 if not r1 else (x - 1.0 if not r0 else 2.0 * x - 1.0))
    den = x if not r2 else (1.0 + 1.5 * x if not r1 else (x + 1.0 if not r0 else 2.0 + x))
    num = x if small else num
    den = 1.0 if small else den
    t = num / den
    hi = (
        _ATAN_HI3
        if not r2
        else (_ATAN_HI[2] if not r1 else (_ATAN_HI[1] if not r0 else _ATAN_HI[0]))
    )
    lo = (
        _ATAN_LO3
        if not r2
        else (_ATAN_LO[2] if not r1 else (_ATAN_LO[1] if not r0 else _ATAN_LO[0]))
    )
    hi = 0.0 if small else hi
    lo = 0.0 if small else lo
    z = t * t
    w = z * z
    s1 = z * (_AT0 + w * (_AT2 + w * (_AT4 + w * (_AT6 + w * (_AT8 + w * _AT10)))))
    s2 = w * (_AT1 + w * (_AT3 + w * (_AT5 + w * (_AT7 + w * _AT9))))
    # small: t - t (s1 + s2), which is hi - ((t (s1 + s2) - lo) - t) with hi = lo = 0 exactly
    return hi - ((t * (s1 + s2) - lo) - t)


@kernel
def atan2(y, x):
    """``atan2(y, x)`` in [-pi, pi], within 1 ulp of numpy's (libm's); C99's signed zeros,
    infinities and nan (fdlibm e_atan2.c, its special cases as selects).

    A plain function of its arguments (no libm call), so that loops over robots that call it
    vectorise.
    """
    ax = abs(x)
    ay = abs(y)
    x_neg = math.copysign(1.0, x) < 0.0  # -0.0 counts as negative, as in C
    z = _atan_nonneg(ay / ax)  # e_atan2.c: atan(|y/x|), then the quadrant
    r = (_PI - (z - _PI_LO)) if x_neg else z
    r = -r if y < 0.0 else r
    r = ((z - _PI_LO) - _PI) if (x_neg & (y < 0.0)) else r
    # x = 0 or y = +-inf (x finite): +-pi/2; both infinite: +-pi/4 or +-3pi/4
    r = math.copysign(_PI_O_2, y) if (ax == 0.0) | ((ay == np.inf) & (ax < np.inf)) else r
    both_inf = (ay == np.inf) & (ax == np.inf)
    r = math.copysign(3.0 * _PI_O_4 if x_neg else _PI_O_4, y) if both_inf else r
    # y = +-0: +-0 for x >= +0, +-pi for x <= -0
    r = (math.copysign(_PI, y) if x_neg else y) if ay == 0.0 else r
    return r if (x == x) & (y == y) else x + y


#: Largest |x|, |y| for which :func:`hypot` has no overflow (x*x + y*y < the largest double).
HYPOT_MAX = 9.4e153
#: Below this max(|x|, |y|) (m, or whatever unit) :func:`hypot` loses relative precision to
#: the squares' gradual underflow (below 1.5e-154 they are subnormal): use libm's there.
HYPOT_MIN = 1.5e-154


@kernel
def hypot(x, y):
    """``sqrt(x**2 + y**2)`` within 1 ulp of numpy's for :data:`HYPOT_MIN` <= max(|x|, |y|)
    <= :data:`HYPOT_MAX` (no rescaling: the compiled forms' distances are far inside that
    range); inf when either is infinite (even with a nan), nan for a nan otherwise."""
    r = math.sqrt(x * x + y * y)
    return np.inf if (abs(x) == np.inf) | (abs(y) == np.inf) else r


_TWO_PI = 2.0 * np.pi  # the double numpy's wrap reduces by (np.mod(., 2 * np.pi))
# _TWO_PI in two parts, the first of 26 bits: n * _TWO_PI_HI and n * _TWO_PI_LO are exact for
# |n| < 2**26, so r below is x - n * _TWO_PI rounded at most twice for |x| < 4e8.
_TWO_PI_HI = math.ldexp(math.floor(math.ldexp(_TWO_PI, 23)), -23)  # 2 pi in [4, 8): 26 bits
_TWO_PI_LO = _TWO_PI - _TWO_PI_HI
#: Largest |a| (rad) :func:`wrap_pi` wraps (within 2 ulp of 2 pi of numpy's); nan beyond.
WRAP_MAX = 4e8


@kernel
def wrap_pi(a):
    """``pi - mod(pi - a, 2 pi)`` (the angle ``a`` wrapped to (-pi, pi], as
    :func:`nonholo.tracking.wrap_angle`), without libm's fmod.

    Identical to numpy's for |a| <= pi; within 2 ulp of 2 pi (1.8e-15 rad) of it for
    |a| <= :data:`WRAP_MAX`, and exact where the result is near 0; nan for a nan, an inf
    and beyond :data:`WRAP_MAX` (where the two-part reduction would return rounding noise
    outside (-pi, pi]; a nan is reported by the simulator's finiteness check).
    """
    x = np.pi - a
    n = np.floor(x / _TWO_PI)  # never below floor(x / 2 pi) (the rounding is monotone)
    r = (x - n * _TWO_PI_HI) - n * _TWO_PI_LO
    r = r + _TWO_PI if r < 0.0 else r  # n one too large: as numpy's mod adds 2 pi to fmod's < 0
    return np.pi - r if abs(a) <= WRAP_MAX else np.nan
