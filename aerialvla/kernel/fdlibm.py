"""sin, cos, tan, atan2, asin, acos of Python floats with the same bits on every machine.

The math module calls the C library, whose last bit depends on the machine: glibc runs FMA or
non-FMA code by CPU (they disagree on about 1 argument in 1,500 for sin and cos, 1 in 3,400 for
atan2) and its algorithms change between versions; a recording's logs and a shard's poses would follow. These
are fdlibm's algorithms (Sun's freely distributable libm, as FreeBSD's msun and musl carry it:
__rem_pio2's medium case, __sin, __cos, atan, atan2) written with Python floats, whose every
operation is one correctly rounded IEEE double operation, so each result depends on the argument
alone. Errors are fdlibm's (below 1 ulp); tan, asin and acos, composed of them, are within a few.
Arguments past |x| = 2^20 pi/2 (which fdlibm reduces with a multi-precision 2/pi) and special
values (infinities, NaN, zeros for atan2) go to the math module: no simulation reaches the
former, and the latter have exact results or raise as math does.

The constants and the order of operations follow fdlibm, whose notice is kept as it asks:
    Copyright (C) 1993 by Sun Microsystems, Inc. All rights reserved.
    Developed at SunPro, a Sun Microsystems, Inc. business.
    Permission to use, copy, modify, and distribute this software is freely granted, provided
    that this notice is preserved.
"""

from __future__ import annotations

import math

# pi/2 in three 33-bit parts and their tails: n * part is exact for |n| < 2^20.
_INVPIO2 = 6.36619772367581382433e-01
_PIO2_1, _PIO2_1T = 1.57079632673412561417e+00, 6.07710050650619224932e-11
_PIO2_2, _PIO2_2T = 6.07710050630396597660e-11, 2.02226624879595063154e-21
_PIO2_3, _PIO2_3T = 2.02226624871116645580e-21, 8.47842766036889956997e-32
_MEDIUM = 1647099.3291652855  # 2^20 pi/2: the reduction below is exact up to here
_PIO4_HI = float.fromhex("0x1.921fcp-1")  # fdlibm's |x| <= pi/4 test (on the high word)
_TINY = float.fromhex("0x1p-26")  # sin(x) rounds to x below this (and keeps the sign of -0.0)
_ATAN_HUGE = float.fromhex("0x1p66")

_S1, _S2, _S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04
_S4, _S5, _S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10
_C1, _C2, _C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05
_C4, _C5, _C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11

_ATANHI = (4.63647609000806093515e-01, 7.85398163397448278999e-01, 9.82793723247329054082e-01,
           1.57079632679489655800e+00)
_ATANLO = (2.26987774529616870924e-17, 3.06161699786838301793e-17, 1.39033110312309984516e-17,
           6.12323399573676603587e-17)
_AT = (3.33333333333329318027e-01, -1.99999999998764832476e-01, 1.42857142725034663711e-01,
       -1.11111104054623557880e-01, 9.09088713343650656196e-02, -7.69187620504482999495e-02,
       6.66107313738753120669e-02, -5.83357013379057348645e-02, 4.97687799461593236017e-02,
       -3.65315727442169155270e-02, 1.62858201153657823623e-02)
_PI, _PI_LO, _PIO2 = 3.1415926535897931160e+00, 1.2246467991473531772e-16, 1.5707963267948965580e+00


def _exponent(x: float) -> int:
    return math.frexp(x)[1]


def _rem_pio2(x: float) -> tuple[int, float, float]:
    """n and y0 + y1 = x - n pi/2 (|y0 + y1| <= pi/4), for finite |x| < 2^20 pi/2."""
    fn = float(round(x * _INVPIO2))
    r = x - fn * _PIO2_1
    w = fn * _PIO2_1T  # good to 85 bits
    y0 = r - w
    ex = _exponent(x)
    if ex - _exponent(y0) > 16:  # cancellation: a second part, good to 118 bits
        t = r
        w = fn * _PIO2_2
        r = t - w
        w = fn * _PIO2_2T - ((t - r) - w)
        y0 = r - w
        if ex - _exponent(y0) > 31:  # and a third, good to 151 bits
            t = r
            w = fn * _PIO2_3
            r = t - w
            w = fn * _PIO2_3T - ((t - r) - w)
            y0 = r - w
    return int(fn), y0, (r - y0) - w


def _ksin(x: float, y: float, tail: bool) -> float:
    """sin(x + y) for |x + y| <= pi/4, y the tail of x when `tail`."""
    z = x * x
    w = z * z
    r = _S2 + z * (_S3 + z * _S4) + z * w * (_S5 + z * _S6)
    v = z * x
    if not tail:
        return x + v * (_S1 + z * r)
    return x - ((z * (0.5 * y - v * r) - y) - v * _S1)


def _kcos(x: float, y: float) -> float:
    """cos(x + y) for |x + y| <= pi/4, y the tail of x."""
    z = x * x
    w = z * z
    r = z * (_C1 + z * (_C2 + z * _C3)) + w * w * (_C4 + z * (_C5 + z * _C6))
    hz = 0.5 * z
    w = 1.0 - hz
    return w + (((1.0 - w) - hz) + (z * r - x * y))


def sin(x: float) -> float:
    x = float(x)
    ax = abs(x)
    if ax <= _PIO4_HI:
        return x if ax < _TINY else _ksin(x, 0.0, False)
    if not ax < _MEDIUM:  # huge, infinite or NaN
        return math.sin(x)
    n, y0, y1 = _rem_pio2(x)
    q = n & 3
    v = _kcos(y0, y1) if q & 1 else _ksin(y0, y1, True)
    return -v if q & 2 else v


def cos(x: float) -> float:
    x = float(x)
    ax = abs(x)
    if ax <= _PIO4_HI:
        return _kcos(x, 0.0)
    if not ax < _MEDIUM:
        return math.cos(x)
    n, y0, y1 = _rem_pio2(x)
    q = n & 3
    v = _ksin(y0, y1, True) if q & 1 else _kcos(y0, y1)
    return -v if q in (1, 2) else v


def tan(x: float) -> float:
    return sin(x) / cos(x)


def _atan(x: float) -> float:
    """atan(x) for finite x."""
    ax = abs(x)
    if ax >= _ATAN_HUGE:
        return math.copysign(_ATANHI[3] + _ATANLO[3], x)
    if ax < 0.4375:
        i, t = -1, x
    elif ax < 0.6875:
        i, t = 0, (2.0 * ax - 1.0) / (2.0 + ax)
    elif ax < 1.1875:
        i, t = 1, (ax - 1.0) / (ax + 1.0)
    elif ax < 2.4375:
        i, t = 2, (ax - 1.5) / (1.0 + 1.5 * ax)
    else:
        i, t = 3, -1.0 / ax
    z = t * t
    w = z * z
    s1 = z * (_AT[0] + w * (_AT[2] + w * (_AT[4] + w * (_AT[6] + w * (_AT[8] + w * _AT[10])))))
    s2 = w * (_AT[1] + w * (_AT[3] + w * (_AT[5] + w * (_AT[7] + w * _AT[9]))))
    if i < 0:
        return t - t * (s1 + s2)
    r = _ATANHI[i] - ((t * (s1 + s2) - _ATANLO[i]) - t)
    return -r if x < 0 else r


def atan2(y: float, x: float) -> float:
    y, x = float(y), float(x)
    if y == 0.0 or x == 0.0 or not (math.isfinite(x) and math.isfinite(y)):
        return math.atan2(y, x)  # exact results (0, pi, pi/2, pi/4 rounded), or NaN
    if x == 1.0:
        return _atan(y)
    k = _exponent(y) - _exponent(x)
    if k > 64:  # |y/x| > 2^63: pi/2 to the last bit
        return math.copysign(_PIO2, y)
    z = 0.0 if x < 0 and k < -64 else _atan(abs(y / x))
    if x > 0:
        return z if y > 0 else -z
    return _PI - (z - _PI_LO) if y > 0 else (z - _PI_LO) - _PI


def asin(x: float) -> float:
    x = float(x)
    if not abs(x) <= 1.0:
        return math.asin(x)  # raises (or NaN) as math does
    return atan2(x, math.sqrt((1.0 - x) * (1.0 + x)))


def acos(x: float) -> float:
    x = float(x)
    if not abs(x) <= 1.0:
        return math.acos(x)
    return atan2(math.sqrt((1.0 - x) * (1.0 + x)), x)
