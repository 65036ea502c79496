"""The PINN loss's residuals and their exact parameter Jacobian, compiled (numba), one network at a time.

Rows of the residual (see ``solvers.pinn``): w_e (T_hat(Phi(x_m)) - A T_hat(x_m) - b(h(x_m))) ordered
(component k, point m); w_o T_hat(0); w_j (dT_hat/dx(0) - dT/dx(0)) row-major; w_a (T_hat(x_t) - T_prev(x_t))
at anchor points, ordered (k, t). The Jacobian is written transposed, (S, P, R), so that J^T J is one batched
matrix product (``torch.bmm``): the cost a Levenberg-Marquardt iteration cannot avoid.

With a_l = W_l h_{l-1} + c_l, h_l = sigma(a_l) (the last layer linear), the output's sensitivity to a_l is
back-propagated as G_L = I, G_l[k, i, m] = sum_j G_{l+1}[k, j, m] W_{l+1}[j, i] sigma'(a_l[i, m]), and
d out_k / d W_l[i, j] = G_l[k, i] h_{l-1}[j], d out_k / d c_l[i] = G_l[k, i].

The pinning term D = dT_hat/dx(0) = W_L S_{L-1} W_{L-1} ... S_1 W_1 (S_l = diag sigma'(a_l(0))) has the closed-form
parameter derivative
  dD/dW_l[i, j] = (B_l S_l)[:, i] R_{l-1}[j, :]                        (S_L = I)
  + sum_{hidden k} sum_i B_k[:, i] V_k[i, :] sigma''(a_k[i]) Z_k[i, p]  (through S_k's dependence on a_k(0))
with B_l = W_L S_{L-1} ... W_{l+1} (n x N_l), R_l = S_l W_l ... S_1 W_1 (N_l x n), V_k = W_k R_{k-1} and
Z_k = d a_k(0) / d theta (N_k x P), propagated forward: Z_k = W_k S_{k-1} Z_{k-1} + [d a_k / d (W_k, c_k)].

Each network is computed by the same compiled loop whatever batch it is in, so its numbers never depend on
the batch; ``torch.bmm`` at one thread computes each slice with one call of the same kernel (tested).
"""

from __future__ import annotations

import numpy as np
import torch
from numba import njit

from solvers.network import CHUNK, GRAM_PRODUCTS, Architecture

ACTIVATION_CODES = {"sigmoid": 0, "tanh": 1}
_NO_ARRAY = np.zeros((1, 1, 1))  # the compiled loop's placeholder for a Jacobian or J^T J not asked for
# how J^T J (with J^T r) is computed from [J r]^T (GRAM_PRODUCTS): "bmm", torch's general batched product (MKL),
# every network of a CHUNK in one call; "syrk", numpy's symmetric rank-k update (its BLAS, OpenBLAS in the wheels)
# one network at a time, half the FLOPs (benchmarks/gram_padding.py); "tiled", the compiled loop ``gram_tiled``,
# half the FLOPs in 4 x 4 register tiles (no BLAS call: faster than both at the PINNs' shapes,
# benchmarks/lm_throughput.py)
__all__ = ["CHUNK", "GRAM_PRODUCTS", "PinnLossKernel", "gram_tiled", "network_outputs"]
# with "syrk" the product reads each network's rows right after the loop wrote them: 4 networks (0.85 MB for the
# paper's network) stay in a 1 MB L2 cache; on the AMD EPYC znver5 0.098 ms per seed-iteration against 0.110 at 16
SYRK_CHUNK = 4


LOG2E = 1.4426950408889634
LN2_HI = 6.93147180369123816490e-01  # ln 2 split in two (Cody-Waite) so that k ln 2 is exact in the high part
LN2_LO = 1.90821492927058770002e-10


@njit(cache=True, fastmath=False, error_model="numpy")
def exp_vectorised(x, out):
    """out <- exp(x) for 1-d arrays, through the code the activation uses (for tests): x = k ln 2 + r,
    |r| <= ln 2 / 2, exp(r) by its Taylor polynomial to degree 13 (truncation < 1e-17 relative), times 2^k
    built in the exponent bits; no calls, so that the loop vectorises (libm's exp is a scalar call, 4x slower
    here). Within 1 ulp of libm on [-708, 709] (tested)."""
    bits = np.empty(x.shape[0], dtype=np.int64)
    _exp_polynomial(x, 1.0, out, bits)
    scale = bits.view(np.float64)
    for m in range(x.shape[0]):
        out[m] *= scale[m]


@njit(cache=True, fastmath={"contract"}, error_model="numpy")
def _exp_polynomial(x, sign, poly, bits):
    """exp(sign x) = poly * 2^k, with the exponent bits of 2^k in bits (see ``exp_vectorised``)."""
    for m in range(x.shape[0]):
        v = sign * x[m]
        v = v if v > -708.0 else -708.0
        v = v if v < 709.0 else 709.0
        k = np.floor(v * LOG2E + 0.5)
        r = (v - k * LN2_HI) - k * LN2_LO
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
        poly[m] = p
        bits[m] = (np.int64(k) + 1023) << 52


@njit(cache=True, fastmath={"contract"}, error_model="numpy")
def _weighted_sum(out, start, weights, first, stride, inputs, count, factor, use_factor, Q):
    """out[m] = (((start + w_0 u_0[m]) + w_1 u_1[m]) + ...) (times factor[m] if use_factor), w_j =
    weights[first + j stride], u_j = inputs[j], m < Q: one fused multiply-add per term, in the order of j, the
    same rounding as adding the terms one pass at a time, but out is read and written once per four terms."""
    j = 0
    while j < count:
        take = min(4, count - j)
        last = use_factor and j + take == count
        w0 = weights[first + j * stride]
        u0 = inputs[j]
        if take == 4:
            w1, w2, w3 = (
                weights[first + (j + 1) * stride],
                weights[first + (j + 2) * stride],
                weights[first + (j + 3) * stride],
            )
            u1, u2, u3 = inputs[j + 1], inputs[j + 2], inputs[j + 3]
            for m in range(Q):
                value = (((start if j == 0 else out[m]) + w0 * u0[m]) + w1 * u1[m]) + w2 * u2[m]
                out[m] = value + w3 * u3[m]
        elif take == 3:
            w1, w2 = weights[first + (j + 1) * stride], weights[first + (j + 2) * stride]
            u1, u2 = inputs[j + 1], inputs[j + 2]
            for m in range(Q):
                out[m] = (((start if j == 0 else out[m]) + w0 * u0[m]) + w1 * u1[m]) + w2 * u2[m]
        elif take == 2:
            w1 = weights[first + (j + 1) * stride]
            u1 = inputs[j + 1]
            for m in range(Q):
                out[m] = ((start if j == 0 else out[m]) + w0 * u0[m]) + w1 * u1[m]
        else:
            for m in range(Q):
                out[m] = (start if j == 0 else out[m]) + w0 * u0[m]
        if last:
            for m in range(Q):
                out[m] *= factor[m]
        j += take
    if count == 0:
        for m in range(Q):
            out[m] = start * factor[m] if use_factor else start


@njit(cache=True, fastmath=False, error_model="numpy")
def _activate(a, slope, code, bits, poly):
    """a <- sigma(a) and slope <- sigma'(a), in place over one unit's points (arrays of one length)."""
    Q = a.shape[0]
    if code == 0:
        _exp_polynomial(a, -1.0, poly, bits)
        scale = bits.view(np.float64)
        for m in range(Q):
            value = 1.0 / (1.0 + poly[m] * scale[m])
            a[m] = value
            slope[m] = value * (1.0 - value)
    else:
        # tanh from exp would cancel near 0: libm's tanh, scalar
        for m in range(Q):
            value = np.tanh(a[m])
            a[m] = value
            slope[m] = 1.0 - value * value


@njit(cache=True, fastmath=False, error_model="numpy")
def _sigma(a: float, code: int) -> float:
    if code == 0:
        return 1.0 / (1.0 + np.exp(-a))
    return np.tanh(a)


@njit(cache=True, fastmath=False, error_model="numpy")
def _slope(value: float, code: int) -> float:
    if code == 0:
        return value * (1.0 - value)
    return 1.0 - value * value


@njit(cache=True, fastmath=False, error_model="numpy")
def _curvature(value: float, code: int) -> float:
    if code == 0:
        return value * (1.0 - value) * (1.0 - 2.0 * value)
    return -2.0 * value * (1.0 - value * value)


@njit(cache=True, fastmath=False, error_model="numpy")
def _pinning_buffers(sizes, P):
    """Scratch arrays for ``_pinning`` (h, R_l, V_l, S_l, sigma'', B_l, Z, next Z), allocated once per batch."""
    L = len(sizes) - 1
    n = sizes[0]
    width = 0
    for l in range(L + 1):
        width = max(width, sizes[l])
    return (
        np.zeros((L + 1, width)),
        np.zeros((L + 1, width, n)),
        np.zeros((L, width, n)),
        np.ones((L, width)),
        np.zeros((L, width)),
        np.zeros((L, n, width)),
        np.zeros((width, P)),
        np.zeros((width, P)),
    )


@njit(cache=True, fastmath=False, error_model="numpy")
def _pinning(theta, sizes, offsets, code, D, dD, want_derivative, buffers):
    """D = dT_hat/dx(0) (n, n) and, if asked, dD/dtheta (n, n, P), for one network (buffers: ``_pinning_buffers``)."""
    L = len(sizes) - 1
    n = sizes[0]
    P = theta.shape[0]
    h, prefix, pre, s0, t0, suffix, Z, Z_new = buffers
    h[:] = 0.0  # h[l]: the input of layer l at x = 0
    prefix[:] = 0.0  # R_l, R_0 = I
    pre[:] = 0.0  # V_l = W_l R_{l-1}
    s0[:] = 1.0
    t0[:] = 0.0
    for q in range(n):
        prefix[0, q, q] = 1.0
    for l in range(L):
        out_width, in_width, base = sizes[l + 1], sizes[l], offsets[l]
        for i in range(out_width):
            a = theta[base + out_width * in_width + i]
            for j in range(in_width):
                a += theta[base + i * in_width + j] * h[l, j]
            for q in range(n):
                v = 0.0
                for j in range(in_width):
                    v += theta[base + i * in_width + j] * prefix[l, j, q]
                pre[l, i, q] = v
            if l < L - 1:
                value = _sigma(a, code)
                s0[l, i] = _slope(value, code)
                t0[l, i] = _curvature(value, code)
                h[l + 1, i] = value
                for q in range(n):
                    prefix[l + 1, i, q] = s0[l, i] * pre[l, i, q]
    for k in range(n):
        for q in range(n):
            D[k, q] = pre[L - 1, k, q]
    if not want_derivative:
        return
    # suffix B_l (n x N_l): B_{L-1} = I, B_{l-1} = (B_l S_l) W_l
    suffix[:] = 0.0
    for k in range(n):
        suffix[L - 1, k, k] = 1.0
    for l in range(L - 1, 0, -1):
        out_width, in_width, base = sizes[l + 1], sizes[l], offsets[l]
        for k in range(n):
            for j in range(in_width):
                v = 0.0
                for i in range(out_width):
                    v += suffix[l, k, i] * s0[l, i] * theta[base + i * in_width + j]
                suffix[l - 1, k, j] = v
    dD[:] = 0.0
    Z[:] = 0.0
    Z_new[:] = 0.0
    for l in range(L):
        out_width, in_width, base = sizes[l + 1], sizes[l], offsets[l]
        for i in range(out_width):
            for j in range(in_width):
                p = base + i * in_width + j
                for k in range(n):
                    bs = suffix[l, k, i] * s0[l, i]
                    for q in range(n):
                        dD[k, q, p] += bs * prefix[l, j, q]
        if l == L - 1:
            break
        # Z_l = W_l S_{l-1} Z_{l-1} + direct terms (Z_{-1} = 0)
        for i in range(out_width):
            row = Z_new[i]
            for p in range(P):
                row[p] = 0.0
            if l > 0:
                for j in range(in_width):
                    weight = theta[base + i * in_width + j] * s0[l - 1, j]
                    previous = Z[j]
                    for p in range(P):
                        row[p] += weight * previous[p]
            for j in range(in_width):
                Z_new[i, base + i * in_width + j] += h[l, j]
            Z_new[i, base + out_width * in_width + i] += 1.0
        for i in range(out_width):
            for p in range(P):
                Z[i, p] = Z_new[i, p]
        for i in range(out_width):
            for k in range(n):
                for q in range(n):
                    outer = suffix[l, k, i] * pre[l, i, q] * t0[l, i]
                    if outer != 0.0:
                        for p in range(P):
                            dD[k, q, p] += outer * Z[i, p]


@njit(cache=True, fastmath={"contract"}, error_model="numpy")
def _forward(theta, sizes, offsets, code, linear, hs, slopes, out, bits, poly):
    """One network at Q points: hs[l] (width, Q) the input of layer l (hs[0] = the points transposed, set by the
    caller), slopes[l] = sigma'(a_l), out (n, Q) the output."""
    L = len(sizes) - 1
    n = sizes[0]
    Q = hs.shape[2]
    for l in range(L):
        out_width, in_width, base = sizes[l + 1], sizes[l], offsets[l]
        target_rows = hs[l + 1] if l < L - 1 else out
        for i in range(out_width):
            a = target_rows[i]
            c = theta[base + out_width * in_width + i]
            # np.int64 and np.bool_, not the literals 1 and False: one compiled variant serves both callers
            _weighted_sum(a, c, theta, base + i * in_width, np.int64(1), hs[l], in_width, a, np.bool_(False), Q)
            if l < L - 1:
                _activate(a, slopes[l, i], code, bits, poly)
            else:
                # the fixed linear part: hs[0] holds X^T
                for q in range(n):
                    w = linear[i, q]
                    h = hs[0, q]
                    for m in range(Q):
                        a[m] += w * h[m]


@njit(cache=True, fastmath=False, error_model="numpy")
def _layer_buffers(sizes, X):
    """Per-layer buffers for the points X (Q, n), points last: hs[l] the input of layer l (hs[0] = X^T, filled
    here), slopes[l] = sigma'(a_l), and the activation's scratch (exponent bits, polynomial)."""
    L = len(sizes) - 1
    Q = X.shape[0]
    width = 0
    for l in range(L + 1):
        width = max(width, sizes[l])
    hs = np.zeros((L, width, Q))
    slopes = np.zeros((L, width, Q))
    for j in range(sizes[0]):
        for m in range(Q):
            hs[0, j, m] = X[m, j]
    return hs, slopes, np.zeros(Q, dtype=np.int64), np.zeros(Q)


@njit(cache=True, fastmath=False, error_model="numpy")
def _outputs(theta_all, X, sizes, offsets, code, linear, result):
    """result (S, n, Q): every network's output at the points X (Q, n)."""
    hs, slopes, bits, poly = _layer_buffers(sizes, X)
    for s in range(theta_all.shape[0]):
        _forward(theta_all[s], sizes, offsets, code, linear, hs, slopes, result[s], bits, poly)


@njit(cache=True, fastmath={"contract"}, error_model="numpy")
def _backpropagate(theta, sizes, offsets, slopes, G):
    """The output's sensitivities to each layer's pre-activations, G[l][k, i, m] = sum_j G[l+1][k, j, m]
    W_{l+1}[j, i] sigma'(a_l[i, m]), from G[L-1] = I (set once by the caller)."""
    L = len(sizes) - 1
    n = sizes[0]
    Q = G.shape[3]
    use_factor = np.bool_(True)  # typed, not the literal True (see _forward)
    for l in range(L - 2, -1, -1):
        out_next, in_next, base_next = sizes[l + 2], sizes[l + 1], offsets[l + 1]
        for k in range(n):
            for i in range(in_next):
                _weighted_sum(
                    G[l, k, i], 0.0, theta, base_next + i, in_next, G[l + 1, k], out_next, slopes[l, i], use_factor, Q
                )


@njit(cache=True, fastmath={"contract"}, error_model="numpy")
def _fill_jacobian(sizes, offsets, A, G, GA, hs, dD, weights, M, K, jt):
    """jt (P, R): the transposed Jacobian of one network's residuals (rows in ``_evaluate``'s order), from its
    layer inputs hs, sensitivities G and pinning derivative dD (n, n, P); GA is scratch for A G at the points."""
    L = len(sizes) - 1
    n = sizes[0]
    w_e, w_o, w_j, w_a = weights[0], weights[1], weights[2], weights[3]
    origin = 2 * M
    first_anchor = 2 * M + 1
    base_rows = n * M + n + n * n
    for l in range(L):
        out_width, in_width, base = sizes[l + 1], sizes[l], offsets[l]
        for k in range(n):
            for i in range(out_width):
                mixed = GA[k, i]
                for m in range(M):
                    mixed[m] = 0.0
                for q in range(n):
                    w = A[k, q]
                    g = G[l, q, i]
                    for m in range(M):
                        mixed[m] += w * g[m]
        for i in range(out_width):
            c_row = base + out_width * in_width + i
            for j in range(in_width + 1):
                p = base + i * in_width + j if j < in_width else c_row
                row = jt[p]
                for k in range(n):
                    g_images = G[l, k, i]
                    g_mixed = GA[k, i]
                    start = k * M
                    if j < in_width:
                        h = hs[l, j]
                        for m in range(M):
                            row[start + m] = w_e * (g_images[M + m] * h[M + m] - g_mixed[m] * h[m])
                        row[n * M + k] = w_o * (g_images[origin] * h[origin])
                        for t in range(K):
                            row[base_rows + k * K + t] = w_a * (g_images[first_anchor + t] * h[first_anchor + t])
                    else:
                        for m in range(M):
                            row[start + m] = w_e * (g_images[M + m] - g_mixed[m])
                        row[n * M + k] = w_o * g_images[origin]
                        for t in range(K):
                            row[base_rows + k * K + t] = w_a * g_images[first_anchor + t]
                for k in range(n):
                    for q in range(n):
                        row[n * M + n + k * n + q] = w_j * dD[k, q, p]


@njit(cache=True, fastmath={"contract"}, error_model="numpy")
def _evaluate(
    theta_all,
    rows,
    X,
    M,
    K,
    sizes,
    offsets,
    code,
    A,
    forcing_t,
    target,
    linear,
    weights,
    anchor_targets,
    r_out,
    jt_out,
    want_jacobian,
    gram_out,
    want_gram,
):
    """Residuals r_out (S, R) and, if asked, transposed Jacobians jt_out (S, P, R), one network after another.
    With want_gram, jt_out (1, P + 1 + padding, R) is one network's [J r]^T, reused, and gram_out[s] receives
    its product with itself (``gram_tiled``) while it is still in the cache.

    X (Q, n) are the points, their images, the origin and the anchor points, in this order (Q = 2M + 1 + K);
    target = dT/dx(0) - linear; linear (n, n) the fixed linear part (zero if none)."""
    S = theta_all.shape[0]
    L = len(sizes) - 1
    n = sizes[0]
    Q = X.shape[0]
    hs, slopes, scratch_bits, scratch_poly = _layer_buffers(sizes, X)
    width = hs.shape[1]
    P = theta_all.shape[1]
    w_e, w_o, w_j, w_a = weights[0], weights[1], weights[2], weights[3]
    origin = 2 * M
    first_anchor = 2 * M + 1
    base_rows = n * M + n + n * n
    out = np.zeros((n, Q))
    G = np.zeros((L, n, width, Q))
    for k in range(n):
        for m in range(Q):
            G[L - 1, k, k, m] = 1.0
    GA = np.zeros((n, width, M))
    D = np.zeros((n, n))
    dD = np.zeros((n, n, P))
    pinning_buffers = _pinning_buffers(sizes, P)
    for s in range(S):
        theta = theta_all[s]
        _forward(theta, sizes, offsets, code, linear, hs, slopes, out, scratch_bits, scratch_poly)
        _pinning(theta, sizes, offsets, code, D, dD, want_jacobian, pinning_buffers)
        r = r_out[s]
        for k in range(n):
            for m in range(M):
                mixed = 0.0
                for q in range(n):
                    mixed += A[k, q] * out[q, m]
                r[k * M + m] = w_e * (out[k, M + m] - mixed - forcing_t[k, m])
            r[n * M + k] = w_o * out[k, origin]
            for q in range(n):
                r[n * M + n + k * n + q] = w_j * (D[k, q] - target[k, q])
            for t in range(K):
                r[base_rows + k * K + t] = w_a * (out[k, first_anchor + t] - anchor_targets[rows[s], k, t])
        if not want_jacobian:
            continue
        jt = jt_out[0] if want_gram else jt_out[s]
        _backpropagate(theta, sizes, offsets, slopes, G)
        _fill_jacobian(sizes, offsets, A, G, GA, hs, dD, weights, M, K, jt)
        if want_gram:
            for i in range(r.shape[0]):  # a loop, not jt[P] = r: numba's broadcast check compiles its error text
                jt[P, i] = r[i]
            gram_tiled(jt, gram_out[s])


@njit(cache=True, fastmath={"reassoc", "contract", "nsz"}, error_model="numpy")
def gram_tiled(a, out):
    """out <- a a^T for a (m, R), both triangles: the lower one's entries in 4 x 4 tiles of rows (16 sums kept
    in registers while the R columns stream past, each a vectorised dot product), mirrored. Each entry is
    summed by the same code whatever the batch (reassociation picks one order per compiled loop)."""
    m, R = a.shape
    whole = m - m % 4
    for i0 in range(0, whole, 4):
        x0, x1, x2, x3 = a[i0], a[i0 + 1], a[i0 + 2], a[i0 + 3]
        for j0 in range(0, i0 + 1, 4):
            y0, y1, y2, y3 = a[j0], a[j0 + 1], a[j0 + 2], a[j0 + 3]
            s00 = s01 = s02 = s03 = s10 = s11 = s12 = s13 = 0.0
            s20 = s21 = s22 = s23 = s30 = s31 = s32 = s33 = 0.0
            for c in range(R):
                u0, u1, u2, u3 = x0[c], x1[c], x2[c], x3[c]
                v0, v1, v2, v3 = y0[c], y1[c], y2[c], y3[c]
                s00 += u0 * v0
                s01 += u0 * v1
                s02 += u0 * v2
                s03 += u0 * v3
                s10 += u1 * v0
                s11 += u1 * v1
                s12 += u1 * v2
                s13 += u1 * v3
                s20 += u2 * v0
                s21 += u2 * v1
                s22 += u2 * v2
                s23 += u2 * v3
                s30 += u3 * v0
                s31 += u3 * v1
                s32 += u3 * v2
                s33 += u3 * v3
            tile = ((s00, s01, s02, s03), (s10, s11, s12, s13), (s20, s21, s22, s23), (s30, s31, s32, s33))
            for i in range(4):
                for j in range(4):
                    out[i0 + i, j0 + j] = tile[i][j]
                    out[j0 + j, i0 + i] = tile[i][j]
    for i in range(whole, m):  # the last m % 4 rows: against 4 rows at a time, then one at a time
        x = a[i]
        for j0 in range(0, whole, 4):
            y0, y1, y2, y3 = a[j0], a[j0 + 1], a[j0 + 2], a[j0 + 3]
            s0 = s1 = s2 = s3 = 0.0
            for c in range(R):
                u = x[c]
                s0 += u * y0[c]
                s1 += u * y1[c]
                s2 += u * y2[c]
                s3 += u * y3[c]
            row = (s0, s1, s2, s3)
            for j in range(4):
                out[i, j0 + j] = row[j]
                out[j0 + j, i] = row[j]
        for j in range(whole, i + 1):
            y = a[j]
            total = 0.0
            for c in range(R):
                total += x[c] * y[c]
            out[i, j] = total
            out[j, i] = total


def _layout(architecture: Architecture):
    """What the compiled loops need to know of the network: the layer sizes (n, N_1, ..., n), each layer's
    offset in the parameter vector (``Architecture.unflatten``'s layout: W row-major, then the bias), the
    activation's code and the fixed linear part (zero if none)."""
    if architecture.activation not in ACTIVATION_CODES:
        raise ValueError(f"no compiled kernel for activation {architecture.activation!r}")
    n = architecture.n
    sizes = np.array([n, *architecture.widths, n], dtype=np.int64)
    lengths = [out * inp + out for out, inp in architecture.layer_sizes]
    offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    linear = architecture.linear_matrix()
    return (
        sizes,
        offsets,
        ACTIVATION_CODES[architecture.activation],
        (np.zeros((n, n)) if linear is None else linear.numpy().copy()),
    )


def network_outputs(architecture: Architecture, theta: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Every network's T_hat at the points (Q, n), (S, n, Q), by the compiled forward pass the residuals use."""
    sizes, offsets, code, linear = _layout(architecture)
    X = np.ascontiguousarray(points.numpy(), dtype=np.float64)
    result = torch.empty(theta.shape[0], architecture.n, len(X), dtype=torch.float64)
    _outputs(np.ascontiguousarray(theta.numpy()), X, sizes, offsets, code, linear, result.numpy())
    return result


class PinnLossKernel:
    """Residuals (S, R) and Jacobians (S, R, P) of the PINN loss on one stage, through the compiled loop."""

    def __init__(
        self,
        architecture: Architecture,
        points: np.ndarray,
        images: np.ndarray,
        forcing: np.ndarray,
        A: np.ndarray,
        dT0: np.ndarray,
        weights: tuple[float, float, float],
        anchor_points: np.ndarray | None = None,
        anchor_targets: torch.Tensor | None = None,
        anchor_weight: float = 0.0,
        gram_row_multiple: int = 1,
        gram_product: str = "tiled",
    ) -> None:
        n = architecture.n
        self.sizes, self.offsets, self.code, self.linear = _layout(architecture)
        self.P = architecture.parameter_count
        self.n, self.M = n, len(points)
        anchors = np.zeros((0, n)) if anchor_points is None else np.asarray(anchor_points, dtype=np.float64)
        self.K = len(anchors)
        self.X = np.ascontiguousarray(np.vstack([points, images, np.zeros((1, n)), anchors]), dtype=np.float64)
        self.forcing_t = np.ascontiguousarray(np.asarray(forcing, dtype=np.float64).T)
        self.A = np.ascontiguousarray(A, dtype=np.float64)
        self.target = np.ascontiguousarray(np.asarray(dT0, dtype=np.float64) - self.linear)
        self.weights = np.array([*weights, anchor_weight], dtype=np.float64)
        self.anchor_targets = (
            np.zeros((1, n, 0)) if anchor_targets is None else np.ascontiguousarray(anchor_targets.numpy())
        )
        self.R = n * self.M + n + n * n + n * self.K
        # [J r]^T's rows (P + 1) padded with zero rows to a multiple of gram_row_multiple for the J^T J product:
        # BLAS kernels work in register tiles and run edge code on other row counts (benchmarks/gram_padding.py)
        self.gram_rows = -(-(self.P + 1) // gram_row_multiple) * gram_row_multiple
        if gram_product not in GRAM_PRODUCTS:
            raise ValueError(f"gram_product must be one of {', '.join(GRAM_PRODUCTS)}; got {gram_product!r}")
        self.gram_product = gram_product
        self.chunk = CHUNK if gram_product == "bmm" else SYRK_CHUNK  # networks per pass through the buffer
        self._buffer: torch.Tensor | None = None  # (chunk, gram_rows, R), reused by every call

    def _run(self, theta: torch.Tensor, rows: torch.Tensor, want_jacobian: bool):
        """r (S, R) and, if asked, the buffer (S, P + 1, R) holding J^T with r as its last row."""
        S = theta.shape[0]
        if want_jacobian:
            jt = torch.empty(S, self.P + 1, self.R, dtype=torch.float64)
            r = jt[:, self.P]
        else:
            jt = None
            r = torch.empty(S, self.R, dtype=torch.float64)
        self._call(
            np.ascontiguousarray(theta.numpy()),
            np.ascontiguousarray(rows.numpy(), dtype=np.int64),
            r.numpy(),
            jt.numpy() if want_jacobian else _NO_ARRAY,
            want_jacobian,
        )
        return r, jt

    def _call(self, theta, rows, r, jt, want_jacobian, gram=None):
        _evaluate(
            theta,
            rows,
            self.X,
            self.M,
            self.K,
            self.sizes,
            self.offsets,
            self.code,
            self.A,
            self.forcing_t,
            self.target,
            self.linear,
            self.weights,
            self.anchor_targets,
            r,
            jt,
            want_jacobian,
            _NO_ARRAY if gram is None else gram,
            gram is not None,
        )

    def residual(self, theta: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
        return self._run(theta, rows, False)[0]

    def residual_and_jacobian(self, theta: torch.Tensor, rows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(r (S, R), J (S, R, P))."""
        r, jt = self._run(theta, rows, True)
        return r.clone(), jt[:, : self.P].transpose(1, 2)

    def _chunk_buffer(self) -> torch.Tensor:
        """The reused (chunk, gram_rows, R) buffer: rows p < P the Jacobian's, row P the residual, the rest zero
        (the compiled loop writes rows <= P only)."""
        if self._buffer is None:
            fill = torch.zeros if self.gram_rows > self.P + 1 else torch.empty
            self._buffer = fill(self.chunk, self.gram_rows, self.R, dtype=torch.float64)
        return self._buffer

    def residual_and_gradient(self, theta: torch.Tensor, rows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(r (S, R), J^T r (S, P)), ``chunk`` networks at a time (the products summed per row, whatever the batch)."""
        S, P = theta.shape[0], self.P
        r = torch.empty(S, self.R, dtype=torch.float64)
        gradient = torch.empty(S, P, dtype=torch.float64)
        buffer = self._chunk_buffer()
        theta_np = np.ascontiguousarray(theta.numpy())
        rows_np = np.ascontiguousarray(rows.numpy(), dtype=np.int64)
        for start in range(0, S, self.chunk):
            stop = min(start + self.chunk, S)
            jt = buffer[: stop - start]
            jt_np = jt.numpy()
            self._call(theta_np[start:stop], rows_np[start:stop], jt_np[:, P], jt_np, True)
            r[start:stop] = jt[:, P]
            gradient[start:stop] = (jt[:, :P] * jt[:, P : P + 1]).sum(-1)
        return r, gradient

    def residual_and_normal_equations(self, theta: torch.Tensor, rows: torch.Tensor):
        """(r (S, R), J^T r (S, P), J^T J (S, P, P)), from the product of [J r]^T with itself.

        Computed ``chunk`` networks at a time through one reused buffer, so that the Jacobian is still in the
        cache when the product reads it; J^T r and J^T J are views into the (S, gram_rows, gram_rows) product (its
        padding rows zero)."""
        S, P = theta.shape[0], self.P
        r = torch.empty(S, self.R, dtype=torch.float64)
        gram = torch.empty(S, self.gram_rows, self.gram_rows, dtype=torch.float64)
        gram_np = gram.numpy()
        buffer = self._chunk_buffer()
        theta_np = np.ascontiguousarray(theta.numpy())
        rows_np = np.ascontiguousarray(rows.numpy(), dtype=np.int64)
        if self.gram_product == "tiled":  # one compiled call: each network's product right after its Jacobian
            self._call(theta_np, rows_np, r.numpy(), buffer[:1].numpy(), True, gram_np)
            return r, gram[:, :P, P], gram[:, :P, :P]
        for start in range(0, S, self.chunk):
            stop = min(start + self.chunk, S)
            jt = buffer[: stop - start]
            jt_np = jt.numpy()
            self._call(theta_np[start:stop], rows_np[start:stop], jt_np[:, P], jt_np, True)
            if self.gram_product == "syrk":
                # numpy hands a matrix times its own transpose to BLAS syrk: one triangle, half the FLOPs
                for network in range(stop - start):
                    np.dot(jt_np[network], jt_np[network].T, out=gram_np[start + network])
            else:
                torch.bmm(jt, jt.transpose(1, 2), out=gram[start:stop])
            r[start:stop] = jt[:, P]
        return r, gram[:, :P, P], gram[:, :P, :P]
