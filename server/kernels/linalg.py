"""Small dense linear algebra and rotation maths for the kernels: Cholesky factor and solves, products,
numpy's NaN-propagating min/max/clip/sign, the rotation exponential and logarithm, the quaternion of a
rotation matrix (Eigen's algorithm, as ``pin.Quaternion(R)``). Shapes are the tick's (3, 6, 7)."""

from __future__ import annotations

import math

from vilc.server.kernels.registry import inline


@inline
def nmax(x, y):
    """np.maximum for scalars: NaN if either is NaN."""
    if math.isnan(x):
        return x
    if math.isnan(y):
        return y
    return x if x >= y else y


@inline
def nmin(x, y):
    """np.minimum for scalars: NaN if either is NaN."""
    if math.isnan(x):
        return x
    if math.isnan(y):
        return y
    return x if x <= y else y


@inline
def nclip(x, lo, hi):
    """np.clip for scalars (NaN stays NaN)."""
    return nmin(nmax(x, lo), hi)


@inline
def nsign(x):
    """np.sign for scalars (NaN stays NaN)."""
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return x  # 0.0, -0.0 or NaN, as numpy gives


@inline
def cholesky(A, L):
    """Lower-triangular L with L L^T = A (A symmetric positive definite, only its lower triangle read).
    A matrix that is not positive definite gives NaN (the square root of a negative), as a NaN input does."""
    n = A.shape[0]
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        d = math.sqrt(s) if s >= 0.0 else math.nan
        L[j, j] = d
        for i in range(j + 1, n):
            t = A[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t / d
        for i in range(j):
            L[i, j] = 0.0


@inline
def cho_solve_vec(L, b, x):
    """x = (L L^T)^-1 b, in place allowed (x may be b)."""
    n = L.shape[0]
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * x[k]
        x[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, n):
            s -= L[k, i] * x[k]
        x[i] = s / L[i, i]


@inline
def matvec(A, x, out):
    """out = A x."""
    for i in range(A.shape[0]):
        s = 0.0
        for j in range(A.shape[1]):
            s += A[i, j] * x[j]
        out[i] = s


@inline
def matTvec(A, x, out):
    """out = A^T x."""
    for j in range(A.shape[1]):
        s = 0.0
        for i in range(A.shape[0]):
            s += A[i, j] * x[i]
        out[j] = s


@inline
def matmul(A, B, out):
    """out = A B (out must not alias A or B; B may be a transposed view)."""
    for i in range(A.shape[0]):
        for j in range(B.shape[1]):
            s = 0.0
            for k in range(A.shape[1]):
                s += A[i, k] * B[k, j]
            out[i, j] = s


@inline
def matmul3(A, B, out):
    """out = A B for 3x3 (out must not alias A or B)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


@inline
def matTmul3(A, B, out):
    """out = A^T B for 3x3 (out must not alias A or B)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = A[0, i] * B[0, j] + A[1, i] * B[1, j] + A[2, i] * B[2, j]


@inline
def quaternion_of(R, q):
    """q = (x, y, z, w) of rotation matrix R: Eigen's algorithm (what ``pin.Quaternion(R).coeffs()`` gives)."""
    t = R[0, 0] + R[1, 1] + R[2, 2]
    if t > 0.0:
        t = math.sqrt(t + 1.0)
        w = 0.5 * t
        t = 0.5 / t
        q[0] = (R[2, 1] - R[1, 2]) * t
        q[1] = (R[0, 2] - R[2, 0]) * t
        q[2] = (R[1, 0] - R[0, 1]) * t
        q[3] = w
        return
    i = 0
    if R[1, 1] > R[0, 0]:
        i = 1
    if R[2, 2] > R[i, i]:
        i = 2
    j = (i + 1) % 3
    k = (j + 1) % 3
    t = math.sqrt(R[i, i] - R[j, j] - R[k, k] + 1.0)
    q[i] = 0.5 * t
    t = 0.5 / t
    q[3] = (R[k, j] - R[j, k]) * t
    q[j] = (R[j, i] + R[i, j]) * t
    q[k] = (R[k, i] + R[i, k]) * t


@inline
def exp3(w0, w1, w2, R):
    """R = exp(S(w)) (Rodrigues), with the Taylor series near zero, as ``pin.exp3``."""
    t2 = w0 * w0 + w1 * w1 + w2 * w2
    t = math.sqrt(t2)
    if t > 1e-4:
        ct = math.cos(t)
        a = math.sin(t) / t
        b = (1.0 - ct) / t2
    else:
        ct = 1.0 - t2 / 2.0
        a = 1.0 - t2 / 6.0
        b = 0.5 - t2 / 24.0
    R[0, 0] = ct + b * w0 * w0
    R[1, 1] = ct + b * w1 * w1
    R[2, 2] = ct + b * w2 * w2
    R[0, 1] = b * w0 * w1 - a * w2
    R[1, 0] = b * w0 * w1 + a * w2
    R[0, 2] = b * w0 * w2 + a * w1
    R[2, 0] = b * w0 * w2 - a * w1
    R[1, 2] = b * w1 * w2 - a * w0
    R[2, 1] = b * w1 * w2 + a * w0


@inline
def log3(R, q, out, off):
    """out[off:off+3] = log(R) (axis times angle in [0, pi]), as ``pin.log3``: through the quaternion,
    accurate near 0 and near pi. ``q``: (4,) scratch."""
    quaternion_of(R, q)
    x, y, z, w = q[0], q[1], q[2], q[3]
    if w < 0.0:
        x, y, z, w = -x, -y, -z, -w
    n = math.sqrt(x * x + y * y + z * z + w * w)  # a slightly off-unit matrix gives a slightly off-unit q
    x, y, z, w = x / n, y / n, z / n, w / n
    s = math.sqrt(x * x + y * y + z * z)  # sin(theta / 2)
    if s > 1e-8:
        f = 2.0 * math.atan2(s, w) / s
    else:  # 2 atan(s / w) / s = 2 / w (1 - s^2 / (3 w^2) + ...) near zero
        f = 2.0 / w * (1.0 - s * s / (3.0 * w * w))
    out[off] = f * x
    out[off + 1] = f * y
    out[off + 2] = f * z


@inline
def eigh_jacobi(A, w, V, B):
    """Eigenvalues w (n,) and eigenvectors V (n, n) (columns) of the symmetric A (n, n), by cyclic Jacobi
    rotations until the off-diagonal part is below rounding (quadratic convergence: 5–8 sweeps for 6x6);
    B (n, n) scratch. Accurate to rounding for any symmetric input; the order of w is not sorted."""
    n = A.shape[0]
    scale = 0.0
    for i in range(n):
        for j in range(n):
            B[i, j] = A[i, j]
            V[i, j] = 1.0 if i == j else 0.0
            scale += A[i, j] * A[i, j]
    for _ in range(60):
        off = 0.0
        for p in range(n - 1):
            for q in range(p + 1, n):
                off += B[p, q] * B[p, q]
        if not off > 1e-34 * scale:  # also ends on NaN: the NaN stays in w
            break
        for p in range(n - 1):
            for q in range(p + 1, n):
                apq = B[p, q]
                if apq == 0.0:
                    continue
                theta = (B[q, q] - B[p, p]) / (2.0 * apq)
                if abs(theta) > 1e150:
                    t = 0.5 / theta
                else:
                    t = 1.0 / (abs(theta) + math.sqrt(theta * theta + 1.0))
                    if theta < 0.0:
                        t = -t
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                for k in range(n):
                    bkp, bkq = B[k, p], B[k, q]
                    B[k, p] = c * bkp - s * bkq
                    B[k, q] = s * bkp + c * bkq
                for k in range(n):
                    bpk, bqk = B[p, k], B[q, k]
                    B[p, k] = c * bpk - s * bqk
                    B[q, k] = s * bpk + c * bqk
                for k in range(n):
                    vkp, vkq = V[k, p], V[k, q]
                    V[k, p] = c * vkp - s * vkq
                    V[k, q] = s * vkp + c * vkq
    for i in range(n):
        w[i] = B[i, i]


@inline
def reconstruct(V, f, out):
    """out = V diag(f) V^T."""
    n = V.shape[0]
    for i in range(n):
        for j in range(n):
            s = 0.0
            for k in range(n):
                s += V[i, k] * f[k] * V[j, k]
            out[i, j] = s
