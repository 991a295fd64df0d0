import math
import random
import struct

import pytest

from aerialvla.kernel import fdlibm


def ulps(a: float, b: float) -> int:
    """Distance in units in the last place between two finite doubles."""
    def key(v: float) -> int:
        i = struct.unpack("<q", struct.pack("<d", v))[0]
        return i if i >= 0 else -(i & 0x7FFFFFFFFFFFFFFF)
    return abs(key(a) - key(b))


def arguments(n: int) -> list[float]:
    rnd = random.Random(14)
    xs = [rnd.uniform(-10.0, 10.0) for _ in range(n)]
    xs += [math.copysign(10 ** rnd.uniform(-12, 6), rnd.random() - 0.5) for _ in range(n // 4)]
    # Near multiples of pi/2, where the reduction cancels most digits.
    xs += [math.nextafter(k * math.pi / 2, math.inf) for k in range(-400, 400)]
    return xs


@pytest.mark.parametrize(("name", "bound"), [("sin", 1), ("cos", 1), ("tan", 2)])
def test_sin_cos_tan_are_within_an_ulp_or_two_of_the_math_module(name, bound):
    ours, ref = getattr(fdlibm, name), getattr(math, name)
    assert max(ulps(ours(x), ref(x)) for x in arguments(20000)) <= bound


def test_atan2_asin_acos_are_close_and_keep_the_special_values():
    rnd = random.Random(5)
    pairs = [(rnd.uniform(-10, 10), rnd.uniform(-10, 10)) for _ in range(20000)]
    pairs += [(math.copysign(10 ** rnd.uniform(-30, 30), rnd.random() - 0.5),
               math.copysign(10 ** rnd.uniform(-30, 30), rnd.random() - 0.5)) for _ in range(5000)]
    assert max(ulps(fdlibm.atan2(y, x), math.atan2(y, x)) for y, x in pairs) <= 1
    special = (0.0, -0.0, 1.0, -1.0, math.inf, -math.inf, 5e-324)
    for y in special:
        for x in special:
            a, b = fdlibm.atan2(y, x), math.atan2(y, x)
            assert a == b and math.copysign(1.0, a) == math.copysign(1.0, b), (y, x)
    assert math.isnan(fdlibm.atan2(math.nan, 1.0))
    xs = [rnd.uniform(-1, 1) for _ in range(20000)] + [1.0, -1.0, 0.0, 1 - 2**-53, -1 + 2**-53]
    for name in ("asin", "acos"):
        ours, ref = getattr(fdlibm, name), getattr(math, name)
        assert max(ulps(ours(x), ref(x)) for x in xs) <= 2
    assert fdlibm.asin(1.0) == math.pi / 2 and fdlibm.acos(-1.0) == math.pi and fdlibm.acos(1.0) == 0.0


def test_signed_zero_and_domain_errors_as_in_the_math_module():
    assert math.copysign(1.0, fdlibm.sin(-0.0)) == -1.0 and fdlibm.cos(-0.0) == 1.0
    for name, bad in (("sin", math.inf), ("cos", -math.inf), ("asin", 1.5), ("acos", -2.0)):
        with pytest.raises(ValueError):
            getattr(fdlibm, name)(bad)
    assert math.isnan(fdlibm.sin(math.nan))
    # Past 2^20 pi/2 the math module reduces the argument.
    assert fdlibm.sin(1e7) == math.sin(1e7)

