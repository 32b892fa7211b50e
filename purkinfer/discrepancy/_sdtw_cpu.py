"""Compiled CPU kernels for soft-DTW: numba, many pairs at once, SIMD across pairs.

Layout: ``P`` independent univariate pairs are packed into chunks of ``W`` lanes; a chunk holds
``x`` as (T1, W) and ``y`` as (T2, W) with the lane axis innermost, so every cell update of the
classic row recursion runs on ``W`` pairs in one SIMD instruction. Chunks are spread over threads
(``numba.prange``).

``math.exp``/``math.log`` do not vectorise in numba without Intel SVML, so the kernels use their
own branch-free exp (Cody–Waite range reduction, Taylor polynomial, exponent built by bit-cast)
and a log specialised to the only range it is ever called on: the soft-min normaliser
s = Σ exp(-(r_k - min r)/γ) lies in [1, 3]. Both are accurate to a few ulp in float64.

The backward pass (Cuturi & Blondel 2017, alg. 2) runs in the same compiled call as the forward
when gradients are wanted, one chunk at a time, so the chunk's accumulated-cost table (a few MB)
is still in cache; the gradients are returned and the autograd Function keeps them.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from llvmlite import ir
from numba import prange
from numba.core import types
from numba.extending import intrinsic, overload


@intrinsic
def _i64_as_f64(typingctx, value):
    sig = types.float64(types.int64)

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.DoubleType())

    return sig, codegen


@intrinsic
def _i32_as_f32(typingctx, value):
    sig = types.float32(types.int32)

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.FloatType())

    return sig, codegen


_LN2 = math.log(2.0)
_LOG2E = 1.0 / _LN2
_LN2_HI = 6.93147180369123816490e-01
_LN2_LO = 1.90821492927058770002e-10


@numba.njit(inline="always", fastmath=True)
def exp_nonpos64(x):
    """exp(x) for x <= 0 (float64); results below 1e-307 flush to ~1e-308."""
    x = max(x, -708.0)
    n = math.floor(x * _LOG2E + 0.5)
    r = (x - n * _LN2_HI) - n * _LN2_LO
    p = 1.0 / 6227020800.0
    p = p * r + 1.0 / 479001600.0
    p = p * r + 1.0 / 39916800.0
    p = p * r + 1.0 / 3628800.0
    p = p * r + 1.0 / 362880.0
    p = p * r + 1.0 / 40320.0
    p = p * r + 1.0 / 5040.0
    p = p * r + 1.0 / 720.0
    p = p * r + 1.0 / 120.0
    p = p * r + 1.0 / 24.0
    p = p * r + 1.0 / 6.0
    p = p * r + 0.5
    p = p * r + 1.0
    p = p * r + 1.0
    return p * _i64_as_f64((np.int64(n) + 1023) << 52)


@numba.njit(inline="always", fastmath=True)
def log_1to3_64(s):
    """log(s) for s in [1, 3] (float64), via log(s) = k ln 2 + 2 atanh((m-1)/(m+1))."""
    k = 1.0 if s > 1.5 else 0.0
    m = s * (1.0 - 0.5 * k)
    z = (m - 1.0) / (m + 1.0)
    z2 = z * z
    q = 1.0 / 23.0
    q = q * z2 + 1.0 / 21.0
    q = q * z2 + 1.0 / 19.0
    q = q * z2 + 1.0 / 17.0
    q = q * z2 + 1.0 / 15.0
    q = q * z2 + 1.0 / 13.0
    q = q * z2 + 1.0 / 11.0
    q = q * z2 + 1.0 / 9.0
    q = q * z2 + 1.0 / 7.0
    q = q * z2 + 1.0 / 5.0
    q = q * z2 + 1.0 / 3.0
    q = q * z2 + 1.0
    return k * _LN2 + 2.0 * z * q


@numba.njit(inline="always", fastmath=True)
def exp_nonpos32(x):
    """exp(x) for x <= 0 (float32)."""
    x = max(x, np.float32(-87.0))
    n = math.floor(x * np.float32(_LOG2E) + np.float32(0.5))
    r = (x - n * np.float32(0.693359375)) - n * np.float32(-2.12194440e-4)
    p = np.float32(1.0 / 40320.0)
    p = p * r + np.float32(1.0 / 5040.0)
    p = p * r + np.float32(1.0 / 720.0)
    p = p * r + np.float32(1.0 / 120.0)
    p = p * r + np.float32(1.0 / 24.0)
    p = p * r + np.float32(1.0 / 6.0)
    p = p * r + np.float32(0.5)
    p = p * r + np.float32(1.0)
    p = p * r + np.float32(1.0)
    return p * _i32_as_f32((np.int32(n) + np.int32(127)) << np.int32(23))


@numba.njit(inline="always", fastmath=True)
def log_1to3_32(s):
    """log(s) for s in [1, 3] (float32)."""
    k = np.float32(1.0) if s > np.float32(1.5) else np.float32(0.0)
    m = s * (np.float32(1.0) - np.float32(0.5) * k)
    z = (m - np.float32(1.0)) / (m + np.float32(1.0))
    z2 = z * z
    q = np.float32(1.0 / 13.0)
    q = q * z2 + np.float32(1.0 / 11.0)
    q = q * z2 + np.float32(1.0 / 9.0)
    q = q * z2 + np.float32(1.0 / 7.0)
    q = q * z2 + np.float32(1.0 / 5.0)
    q = q * z2 + np.float32(1.0 / 3.0)
    q = q * z2 + np.float32(1.0)
    return k * np.float32(_LN2) + np.float32(2.0) * z * q


def exp_fn(x):
    """exp(x) for x <= 0 in the precision of ``x`` (compiled only)."""
    raise NotImplementedError("numba-only")


def log_fn(s):
    """log(s) for s in [1, 3] in the precision of ``s`` (compiled only)."""
    raise NotImplementedError("numba-only")


def big_like(x):
    """The finite stand-in for +inf in the precision of ``x`` (compiled only): finite, so the
    min-shifted soft-min never forms inf - inf."""
    raise NotImplementedError("numba-only")


@overload(exp_fn, inline="always")
def _exp_fn_impl(x):
    if x == types.float64:
        return lambda x: exp_nonpos64(x)
    if x == types.float32:
        return lambda x: exp_nonpos32(x)


@overload(log_fn, inline="always")
def _log_fn_impl(s):
    if s == types.float64:
        return lambda s: log_1to3_64(s)
    if s == types.float32:
        return lambda s: log_1to3_32(s)


@overload(big_like, inline="always")
def _big_like_impl(x):
    if x == types.float64:
        return lambda x: 1e300
    if x == types.float32:
        return lambda x: np.float32(1e30)


@numba.njit(inline="always")
def _lane_band(n1, n2, t1, t2, radius, lo, hi):
    """Per-lane allowed range lo[w] <= j - i <= hi[w]; returns the union over the lanes."""
    lo_u = t2
    hi_u = -t1
    for w in range(n1.shape[0]):
        if radius < 0:
            lo[w] = -t1
            hi[w] = t2
        else:
            lo[w] = min(0, n2[w] - n1[w]) - radius
            hi[w] = max(0, n2[w] - n1[w]) + radius
        lo_u = min(lo_u, lo[w])
        hi_u = max(hi_u, hi[w])
    return lo_u, hi_u


@numba.njit(parallel=True, fastmath=True, cache=True)
def forward(xc, yc, n1c, n2c, gamma, radius):
    """Values only. xc (C, T1, W), yc (C, T2, W); lane w of chunk c aligns its first
    n1c[c, w] samples of x with its first n2c[c, w] of y; radius < 0: no band."""
    n_chunks, t1, width = xc.shape
    t2 = yc.shape[1]
    dt = xc.dtype.type
    inv_g = dt(1.0) / gamma
    big = big_like(gamma)
    out = np.empty((n_chunks, width), dtype=xc.dtype)
    for c in prange(n_chunks):
        x = xc[c]
        y = yc[c]
        n1 = n1c[c]
        n2 = n2c[c]
        lo = np.empty(width, dtype=np.int64)
        hi = np.empty(width, dtype=np.int64)
        lo_u, hi_u = _lane_band(n1, n2, t1, t2, radius, lo, hi)
        prev = np.full((t2 + 1, width), big, dtype=xc.dtype)
        cur = np.full((t2 + 1, width), big, dtype=xc.dtype)
        prev[0, :] = 0.0
        for i in range(t1):
            j0 = max(0, i + lo_u)
            j1 = min(t2 - 1, i + hi_u)
            cur[j0, :] = big
            if j1 + 2 <= t2:
                cur[j1 + 2, :] = big
            for j in range(j0, j1 + 1):
                for w in range(width):
                    diff = x[i, w] - y[j, w]
                    a = prev[j, w]
                    b = prev[j + 1, w]
                    e = cur[j, w]
                    m = min(a, min(b, e))
                    s = exp_fn((m - a) * inv_g) + exp_fn((m - b) * inv_g) + exp_fn((m - e) * inv_g)
                    val = diff * diff + m - gamma * log_fn(s)
                    ok = (j - i >= lo[w]) and (j - i <= hi[w])
                    cur[j + 1, w] = val if ok else big
            for w in range(width):
                if n1[w] == i + 1:
                    out[c, w] = cur[n2[w], w]
            prev, cur = cur, prev
    return out


@numba.njit(parallel=True, fastmath=True, cache=True)
def forward_backward(xc, yc, n1c, n2c, gamma, radius):
    """Values and gradients. xc (C, T1 + 1, W), yc (C, T2 + 1, W) carry one trailing zero
    sample so successor costs past the grid are formed without branches (their E is zero)."""
    n_chunks, t1p, width = xc.shape
    t1 = t1p - 1
    t2 = yc.shape[1] - 1
    dt = xc.dtype.type
    inv_g = dt(1.0) / gamma
    zero = dt(0.0)
    one = dt(1.0)
    big = big_like(gamma)
    out = np.empty((n_chunks, width), dtype=xc.dtype)
    gxc = np.zeros((n_chunks, t1, width), dtype=xc.dtype)
    gyc = np.zeros((n_chunks, t2, width), dtype=xc.dtype)
    for c in prange(n_chunks):
        x = xc[c]
        y = yc[c]
        n1 = n1c[c]
        n2 = n2c[c]
        lo = np.empty(width, dtype=np.int64)
        hi = np.empty(width, dtype=np.int64)
        lo_u, hi_u = _lane_band(n1, n2, t1, t2, radius, lo, hi)
        # r[i + 1, j + 1] = R(i, j); row/column 0 and T+1 are the boundary. Only the cells the
        # recursions read are written (the union band plus one BIG cell either side).
        r = np.empty((t1 + 2, t2 + 2, width), dtype=xc.dtype)
        r[0, :, :] = big
        r[t1 + 1, :, :] = big
        r[:, 0, :] = big
        r[:, t2 + 1, :] = big
        r[0, 0, :] = 0.0
        for i in range(t1):
            j0 = max(0, i + lo_u)
            j1 = min(t2 - 1, i + hi_u)
            r[i + 1, j0, :] = big
            r[i + 1, j1 + 2, :] = big
            for j in range(j0, j1 + 1):
                for w in range(width):
                    diff = x[i, w] - y[j, w]
                    a = r[i, j, w]
                    b = r[i, j + 1, w]
                    e = r[i + 1, j, w]
                    m = min(a, min(b, e))
                    s = exp_fn((m - a) * inv_g) + exp_fn((m - b) * inv_g) + exp_fn((m - e) * inv_g)
                    val = diff * diff + m - gamma * log_fn(s)
                    ok = (j - i >= lo[w]) and (j - i <= hi[w])
                    r[i + 1, j + 1, w] = val if ok else big
        for w in range(width):
            out[c, w] = r[n1[w], n2[w], w]
        # Backward: E(i, j) = sum over successors s of E(s) exp((R(s) - D(s) - R(i, j))/γ),
        # R(s) - D(s) being the soft-min the successor took; E = 1 at each lane's end cell.
        # Cells past a lane's end only have successors past it, so their E stays zero.
        e_next = np.zeros((t2 + 1, width), dtype=xc.dtype)
        e_cur = np.zeros((t2 + 1, width), dtype=xc.dtype)
        gx = gxc[c]
        gy = gyc[c]
        acc = np.zeros(width, dtype=xc.dtype)
        for i in range(t1 - 1, -1, -1):
            j0 = max(0, i + lo_u)
            j1 = min(t2 - 1, i + hi_u)
            e_cur[:, :] = 0.0
            acc[:] = 0.0
            for j in range(j1, j0 - 1, -1):
                for w in range(width):
                    rv = r[i + 1, j + 1, w]
                    d_down = x[i + 1, w] - y[j, w]
                    d_right = x[i, w] - y[j + 1, w]
                    d_diag = x[i + 1, w] - y[j + 1, w]
                    w_down = exp_fn(min(zero, (r[i + 2, j + 1, w] - d_down * d_down - rv) * inv_g))
                    w_right = exp_fn(min(zero, (r[i + 1, j + 2, w] - d_right * d_right - rv) * inv_g))
                    w_diag = exp_fn(min(zero, (r[i + 2, j + 2, w] - d_diag * d_diag - rv) * inv_g))
                    seed = one if (n1[w] == i + 1 and n2[w] == j + 1) else zero
                    ev = e_next[j, w] * w_down + e_cur[j + 1, w] * w_right + e_next[j + 1, w] * w_diag + seed
                    e_cur[j, w] = ev
                    g = dt(2.0) * (x[i, w] - y[j, w]) * ev
                    acc[w] += g
                    gy[j, w] -= g
            gx[i, :] = acc
            e_next, e_cur = e_cur, e_next
    return out, gxc, gyc


#: Lanes per chunk: four AVX-512 registers, so four independent dependency chains per cell
#: hide the latency of exp/log (one register per chunk runs ~3x slower, measured).
_WIDTH = {np.dtype(np.float64): 32, np.dtype(np.float32): 64}


def _pack(a: np.ndarray, width: int, extra: int = 0) -> np.ndarray:
    """(P, T) -> (ceil(P/W), T + extra, W), zero-padding the last chunk and ``extra`` samples."""
    p, t = a.shape
    n_chunks = -(-p // width)
    buf = np.zeros((n_chunks * width, t + extra), dtype=a.dtype)
    buf[:p, :t] = a
    t = t + extra
    return np.ascontiguousarray(buf.reshape(n_chunks, width, t).transpose(0, 2, 1))


def _unpack(a: np.ndarray, p: int) -> np.ndarray:
    """(C, T, W) -> (P, T)."""
    c, t, w = a.shape
    return a.transpose(0, 2, 1).reshape(c * w, t)[:p]


def soft_dtw_pairs(
    x: np.ndarray,
    y: np.ndarray,
    gamma: float,
    radius: int,
    with_grad: bool,
    n1: np.ndarray | None = None,
    n2: np.ndarray | None = None,
):
    """Soft-DTW of P univariate pairs: x (P, T1), y (P, T2) contiguous float32/float64.

    ``n1``/``n2`` (P,) are the valid lengths of each pair (default T1/T2); ``radius`` is the
    Sakoe–Chiba radius (< 0: none), applied to each pair's own lengths.
    Returns values (P,) and, if ``with_grad``, d value / d x (P, T1) and d value / d y (P, T2).
    """
    dtype = x.dtype
    width = _WIDTH[dtype]
    p, t1 = x.shape
    t2 = y.shape[1]
    xc = _pack(x, width, int(with_grad))
    yc = _pack(y, width, int(with_grad))
    n1c = _pack_lengths(n1, p, t1, width)
    n2c = _pack_lengths(n2, p, t2, width)
    g = dtype.type(gamma)
    if with_grad:
        out, gxc, gyc = forward_backward(xc, yc, n1c, n2c, g, int(radius))
        return out.reshape(-1)[:p], _unpack(gxc, p), _unpack(gyc, p)
    out = forward(xc, yc, n1c, n2c, g, int(radius))
    return out.reshape(-1)[:p], None, None


def _pack_lengths(n, p, t, width):
    n_chunks = -(-p // width)
    buf = np.full(n_chunks * width, t, dtype=np.int64)
    if n is not None:
        buf[:p] = n
    return buf.reshape(n_chunks, width)
