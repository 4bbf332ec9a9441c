#!/usr/bin/env python3
"""The ziggurat tables of agent/src/noise.rs (256 layers of f(x) = exp(-x^2/2), x >= 0).

Marsaglia & Tsang (2000), "The Ziggurat Method for Generating Random Variables", J. Stat.
Softw. 5(8): layers 1..255 are the rectangles [0, x_i] x [f(x_i), f(x_{i+1})] of equal area
v; layer 0 is [0, x_0] x [0, f(r)] with x_0 = v / f(r), whose part beyond r = x_1 stands for
the tail. r solves x_256 = 0 (the top layer reaches f = 1). Computed with mpmath at 60
digits and printed as the f64 nearest each value (as bits, so the Rust file needs no
decimal parsing to be exact). Run: python3 scripts/ziggurat_tables.py > tables.rs.txt
"""
import struct
from mpmath import mp, mpf, exp, sqrt, log, erfc, findroot

mp.dps = 60
N = 256


def f(x):
    return exp(-x * x / 2)


def finv(y):
    return sqrt(-2 * log(y))


def tail_area(r):
    # integral_r^inf exp(-x^2/2) dx
    return sqrt(mp.pi / 2) * erfc(r / sqrt(2))


def layers(r):
    v = r * f(r) + tail_area(r)
    xs = [v / f(r), r]
    for _ in range(2, N):
        y = f(xs[-1]) + v / xs[-1]
        if y >= 1:
            return v, xs, y
        xs.append(finv(y))
    y = f(xs[-1]) + v / xs[-1]
    return v, xs, y


def excess(r):
    v, xs, y = layers(r)
    if len(xs) < N:
        return mpf(1) + (N - len(xs))  # too few layers: r too small
    return y - 1


lo, hi = mpf("3.0"), mpf("4.0")
for _ in range(200):
    mid = (lo + hi) / 2
    if excess(mid) > 0:
        lo = mid
    else:
        hi = mid
r = (lo + hi) / 2
v, xs, y = layers(r)
xs.append(mpf(0))
assert len(xs) == N + 1, len(xs)
fs = [f(x) for x in xs]
fs[0] = f(r)  # layer 0 lies under f(r)


def bits(x):
    return "0x%016x" % struct.unpack("<Q", struct.pack("<d", float(x)))[0]


print("// r = %s, v = %s" % (mp.nstr(r, 20), mp.nstr(v, 20)))
print("pub(super) const R: f64 = f64::from_bits(%s);" % bits(r))
print("/// The layers' common area (the tests check the tables against it).")
print("#[cfg(test)]")
print("pub(super) const V: f64 = f64::from_bits(%s);" % bits(v))
print("pub(super) const X: [u64; %d] = [" % (N + 1))
for i in range(0, N + 1, 4):
    print("    " + ", ".join(bits(x) for x in xs[i:i + 4]) + ",")
print("];")
print("pub(super) const F: [u64; %d] = [" % (N + 1))
for i in range(0, N + 1, 4):
    print("    " + ", ".join(bits(x) for x in fs[i:i + 4]) + ",")
print("];")
