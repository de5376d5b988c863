"""Kernel of the tick's State record (:meth:`vilc.server.telemetry.Telemetry.record`): every field written
into the fixed-layout protobuf bytes (the fields are unaligned in the message, so byte by byte, floats
through one aligned scratch value), then the record into the history ring."""

from __future__ import annotations

import numpy as np

from vilc.server.kernels.registry import inline, kernel, warmer

#: the float fields the kernel writes, in the order of its ``offsets`` argument
FIELDS = ("time", "wall_time", "q", "dq", "tau_J", "tau_ext_hat", "O_T_EE", "O_F_ext_hat_K", "O_dP_EE",
          "Lambda_diag", "tau_c", "O_F_c", "O_F_coriolis", "O_T_EE_d", "q_d", "K", "D", "K_q", "D_q",
          "stream_sent_time", "gripper_width")
#: the integer fields, in the order of ``int_off``, and their widths [bytes]
INTEGERS = (("seq", 8), ("skill_id", 4), ("skill_state", 1), ("compute_ns", 4), ("period_ns", 4), ("backend_ns", 4),
            ("deadline_misses", 8), ("stream_seq", 8), ("safety.stream_refused", 4), ("safety.stream_superseded", 4),
            ("safety.stream_stale", 4), ("safety.stream_jump", 4), ("safety.stream_lead", 4), ("publish_ns", 4),
            ("model_ns", 4))
U32 = 0xFFFFFFFF


@inline
def put(u8, off, x, scratch, bytes8):
    """Write float ``x`` as 8 little-endian bytes at ``u8[off:off + 8]`` (``bytes8`` views ``scratch``)."""
    scratch[0] = x
    for j in range(8):
        u8[off + j] = bytes8[j]


@inline
def put_vector(u8, off, v, scratch, bytes8):
    """Write the floats of ``v`` one after the other at ``u8[off:]``, 8 bytes each."""
    for i in range(v.shape[0]):
        put(u8, off + 8 * i, v[i], scratch, bytes8)


@inline
def put_column_major(u8, off, T, rows, scratch, bytes8):
    """T's first ``rows`` rows into a column-major 4x4 slot."""
    for j in range(4):
        for i in range(rows):
            put(u8, off + 8 * (4 * j + i), T[i, j], scratch, bytes8)


@inline
def put_uint(u8, off, value, nbytes):
    """The low ``nbytes`` bytes of ``value`` (uint64), little-endian: the value modulo 2^(8 nbytes)."""
    for j in range(nbytes):
        u8[off + j] = (value >> np.uint64(8 * j)) & np.uint64(0xFF)


@kernel
def record(u8, off, t, wall_time, q, dq, tau_J, tau_ext_hat, O_T_EE, F, twist, Lambda, lambda_ready, tau, wrench,
           coriolis_wrench, cartesian, R_d, p_d, q_d, K, D, K_q, D_q, sent_time, gripper_width, counts, counts_off,
           scratch, int_off, seq, skill_id, skill_state, compute_ns, period_ns, backend_ns, deadline_misses, stream_seq,
           refused, superseded, stale, jump, lead, publish_ns, model_ns, ring, row):
    """The State's float fields at byte offsets ``off`` (int64, FIELDS' order) of the record ``u8``. The
    desired pose (``cartesian``) or joints, the other NaN; Lambda's diagonal if ``lambda_ready``, else 0.
    The safety counters ``counts`` (uint64) as fixed32 (wrapping) at ``counts_off``; the integers at ``int_off``
    (INTEGERS' order): the counters wrapped to their width, the times (ns, >= 0) saturated at 2^32 - 1. Then
    ``u8`` into ``ring[row]``. ``scratch``: (1,) float64."""
    b = scratch.view(np.uint8)
    for k in range(counts.shape[0]):
        c = counts[k]
        for j in range(4):  # little-endian low 4 bytes: the value modulo 2^32
            u8[counts_off[k] + j] = (c >> np.uint64(8 * j)) & np.uint64(0xFF)
    put(u8, off[0], t, scratch, b)
    put(u8, off[1], wall_time, scratch, b)
    put_vector(u8, off[2], q, scratch, b)
    put_vector(u8, off[3], dq, scratch, b)
    put_vector(u8, off[4], tau_J, scratch, b)
    put_vector(u8, off[5], tau_ext_hat, scratch, b)
    put_column_major(u8, off[6], O_T_EE, 4, scratch, b)
    put_vector(u8, off[7], F, scratch, b)
    put_vector(u8, off[8], twist, scratch, b)
    for i in range(6):
        put(u8, off[9] + 8 * i, Lambda[i, i] if lambda_ready else 0.0, scratch, b)
    put_vector(u8, off[10], tau, scratch, b)
    put_vector(u8, off[11], wrench, scratch, b)
    put_vector(u8, off[12], coriolis_wrench, scratch, b)
    for i in range(q_d.shape[0]):
        put(u8, off[14] + 8 * i, np.nan if cartesian else q_d[i], scratch, b)
    for j in range(4):
        for i in range(3):
            x = np.nan
            if cartesian:
                x = R_d[i, j] if j < 3 else p_d[i]
            put(u8, off[13] + 8 * (4 * j + i), x, scratch, b)
    for i in range(6):
        for j in range(6):
            put(u8, off[15] + 8 * (6 * i + j), K[i, j], scratch, b)
            put(u8, off[16] + 8 * (6 * i + j), D[i, j], scratch, b)
    put_vector(u8, off[17], K_q, scratch, b)
    put_vector(u8, off[18], D_q, scratch, b)
    put(u8, off[19], sent_time, scratch, b)
    put(u8, off[20], gripper_width, scratch, b)
    put_uint(u8, int_off[0], np.uint64(seq), 8)
    put_uint(u8, int_off[1], np.uint64(skill_id), 4)
    put_uint(u8, int_off[2], np.uint64(skill_state), 1)
    put_uint(u8, int_off[3], np.uint64(min(compute_ns, U32)), 4)
    put_uint(u8, int_off[4], np.uint64(min(period_ns, U32)), 4)
    put_uint(u8, int_off[5], np.uint64(min(backend_ns, U32)), 4)
    put_uint(u8, int_off[6], deadline_misses, 8)
    put_uint(u8, int_off[7], stream_seq, 8)
    put_uint(u8, int_off[8], np.uint64(refused), 4)
    put_uint(u8, int_off[9], np.uint64(superseded), 4)
    put_uint(u8, int_off[10], np.uint64(stale), 4)
    put_uint(u8, int_off[11], np.uint64(jump), 4)
    put_uint(u8, int_off[12], np.uint64(lead), 4)
    put_uint(u8, int_off[13], np.uint64(min(publish_ns, U32)), 4)
    put_uint(u8, int_off[14], np.uint64(min(model_ns, U32)), 4)
    for j in range(u8.shape[0]):
        ring[row, j] = u8[j]


@warmer
def _warm() -> None:
    z7, z6 = np.zeros(7), np.zeros(6)
    T = np.eye(4)
    record(np.zeros(4096, dtype=np.uint8), np.arange(len(FIELDS), dtype=np.int64) * 8, 0.0, 0.0, z7, z7, z7, z7, T, z6,
           z6, np.eye(6), True, z7, z6, z6, True, np.eye(3), np.zeros(3), z7, np.eye(6), np.eye(6), z7, z7, 0.0, 0.0,
           np.zeros(10, dtype=np.uint64), np.arange(10, dtype=np.int64) * 4 + 2000, np.zeros(1),
           np.arange(len(INTEGERS), dtype=np.int64) * 8 + 3000, 0, 0, 0, 0, 0, 0, np.uint64(0), np.uint64(0), 0, 0, 0,
           0, 0, 0, 0, np.zeros((2, 4096), dtype=np.uint8), 0)
