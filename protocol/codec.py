"""The only module that turns vilc messages into bytes and back.

Every top-level message carries ``protocol_version`` in field 1; :func:`decode` refuses bytes that
are too large, do not parse, or carry another version, with a :class:`CodecError` that says which
message, what was wrong and what to do.

``State`` — published every tick — has a fixed layout (see ``state.proto``), so
:class:`StateLayout` can encode it into a preallocated buffer in place (no allocation, about 3 µs)
and decode a whole recording into numpy columns in one pass. Its output is byte-identical to
protobuf's own encoder, which the tests check.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TypeVar

import numpy as np
from google.protobuf.message import DecodeError, Message

from vilc.protocol import common_pb2, lease_pb2, limits, model_pb2, robot_pb2, sim_pb2, skill_pb2, state_pb2, stream_pb2

PROTOCOL_VERSION: int = common_pb2.PROTOCOL_VERSION

M = TypeVar("M", bound=Message)

#: The largest payload accepted per message type [bytes] (the requests' limits: vilc.protocol.limits).
MAX_SIZE: dict[type[Message], int] = {
    skill_pb2.SkillCommand: limits.MAX_BYTES_SKILL_COMMAND,
    skill_pb2.SkillReply: 64 << 10,
    skill_pb2.StatusUpdate: 64 << 10,
    stream_pb2.StreamTarget: limits.MAX_BYTES_STREAM_TARGET,
    state_pb2.State: 16 << 10,
    state_pb2.StateBatch: 512 << 20,
    state_pb2.HistoryRequest: limits.MAX_BYTES_HISTORY_REQUEST,
    sim_pb2.SimRequest: limits.MAX_BYTES_SIM_REQUEST,
    sim_pb2.SimReply: 64 << 20,
    robot_pb2.RobotRequest: limits.MAX_BYTES_ROBOT_REQUEST,
    robot_pb2.RobotReply: 64 << 10,
    common_pb2.ServerInfo: limits.MAX_BYTES_DEFAULT,
    common_pb2.Refusal: 64 << 10,
    model_pb2.ImpedanceModel: limits.MAX_BYTES_MODEL,
    lease_pb2.LeaseRequest: 1 << 10,
    lease_pb2.LeaseReply: 4 << 10,
}


class CodecError(ValueError):
    """Bytes that are not a valid vilc message of the expected type and version."""


def encode(msg: Message) -> bytes:
    """Serialize a top-level message, stamping the protocol version."""
    if msg.DESCRIPTOR.fields_by_name.get("protocol_version") is None:
        raise TypeError(f"{msg.DESCRIPTOR.full_name} is not a top-level vilc message (no protocol_version)")
    msg.protocol_version = PROTOCOL_VERSION  # type: ignore[attr-defined]
    return msg.SerializeToString()


#: the protocol versions whose encoding of a message is this version's, by message: a stored message
#: (a recording) of any of them is read as it is. On the wire only this side's own version is taken.
STORED_VERSIONS: dict[str, tuple[int, ...]] = {
    name: (1, PROTOCOL_VERSION) for name in ("vilc.State", "vilc.StatusUpdate", "vilc.StreamTarget", "vilc.ImpedanceModel")
}


def decode(cls: type[M], data: bytes | bytearray | memoryview, *, what: str = "", stored: bool = False) -> M:
    """Parse ``data`` as ``cls``; raise :class:`CodecError` naming the message and the reason.
    ``stored``: bytes from a file, which may come from an older version with the same encoding of
    ``cls`` (:data:`STORED_VERSIONS`)."""
    name = cls.DESCRIPTOR.full_name
    where = f" ({what})" if what else ""
    limit = MAX_SIZE.get(cls, limits.MAX_BYTES_DEFAULT)
    if len(data) > limit:
        raise CodecError(f"{name}{where}: {len(data)} bytes is over the {limit}-byte limit for this message")
    msg = cls()
    try:
        msg.ParseFromString(bytes(data))
    except (DecodeError, RecursionError, ValueError, TypeError) as exc:  # whatever bytes: one error type
        raise CodecError(f"{name}{where}: not a valid {name} ({exc}); is the sender a vilc {name} encoder?") from None
    version = getattr(msg, "protocol_version", None)
    if version != PROTOCOL_VERSION and not (stored and version in STORED_VERSIONS.get(name, ())):
        if version == 0:
            raise CodecError(
                f"{name}{where}: protocol_version is missing (0); "
                f"these bytes are not a vilc message, or come from an encoder that did not use vilc.protocol.codec"
            )
        raise CodecError(
            f"{name}{where}: protocol_version {version} is not this side's version {PROTOCOL_VERSION}; "
            f"install the same vilc version on server and client"
        )
    return msg


def refusal_bytes(field: str, reason: str) -> bytes:
    """An encoded ``Refusal``, the payload of an error reply — the one shape of every refusal: ``field``
    (the request's field at fault, e.g. ``"start.min_jerk_joints.duration"``) first, then ``reason``."""
    return encode(common_pb2.Refusal(field=field, reason=reason))


def model_hash(model: model_pb2.ImpedanceModel) -> str:
    """sha256 of an ImpedanceModel's content (every field but ``content_hash`` and the version),
    serialized deterministically: the exporter writes it, the server checks it."""
    import hashlib

    m = model_pb2.ImpedanceModel()
    m.CopyFrom(model)
    m.content_hash = ""
    m.protocol_version = 0
    return hashlib.sha256(m.SerializeToString(deterministic=True)).hexdigest()


# --------------------------------------------------------------------------- fixed-layout State

#: Length of every repeated field of State. Shapes are fixed so the layout is fixed.
STATE_ARRAYS: dict[str, int] = {
    "q": 7, "dq": 7, "tau_J": 7, "tau_ext_hat": 7, "O_T_EE": 16, "O_F_ext_hat_K": 6, "O_dP_EE": 6,
    "tau_c": 7, "O_F_c": 6, "O_T_EE_d": 16, "q_d": 7, "K": 36, "D": 36, "K_q": 7, "D_q": 7, "O_F_coriolis": 6,
    "Lambda_diag": 6,
}

_WIRE_DTYPE = {1: "<f8", 5: "<u4"}  # wire type → numpy dtype (fixed64 fields get "<u8" below)


@dataclass(frozen=True)
class FieldSlot:
    """Where one State field's value lies in an encoded State."""

    name: str  # "q", "seq", "safety.torque_clamp"
    offset: int
    dtype: str
    count: int


def _read_varint(buf: bytes, i: int) -> tuple[int, int]:
    shift = value = 0
    while True:
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        if not b & 0x80:
            return value, i
        shift += 7


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def _slots(desc, buf: bytes, start: int, end: int, base: int, prefix: str) -> list[FieldSlot]:
    slots: list[FieldSlot] = []
    i = start
    while i < end:
        key, i = _read_varint(buf, i)
        number, wire = key >> 3, key & 7
        field = desc.fields_by_number[number]
        name = prefix + field.name
        if wire == 0:  # varint: only small enums/uint32 whose value is a single byte
            slots.append(FieldSlot(name, base + i, "u1", 1))
            _, i = _read_varint(buf, i)
        elif wire in (1, 5):
            dtype = _WIRE_DTYPE[wire]
            if field.type == field.TYPE_FIXED64:
                dtype = "<u8"
            slots.append(FieldSlot(name, base + i, dtype, 1))
            i += 8 if wire == 1 else 4
        elif wire == 2:
            length, i = _read_varint(buf, i)
            if field.message_type is not None:
                slots += _slots(field.message_type, buf, i, i + length, base, name + ".")
            else:  # packed repeated doubles
                slots.append(FieldSlot(name, base + i, "<f8", length // 8))
            i += length
        else:  # pragma: no cover - the template has no other wire types
            raise AssertionError(f"unexpected wire type {wire} in State template")
    return slots


def _template() -> state_pb2.State:
    """A State with every field present (nonzero scalars so that offsets are found)."""
    s = state_pb2.State(protocol_version=PROTOCOL_VERSION)
    for name, n in STATE_ARRAYS.items():
        getattr(s, name).extend([1.0] * n)
    for f in s.DESCRIPTOR.fields:
        if f.name in STATE_ARRAYS or f.name == "protocol_version":
            continue
        if f.message_type is not None:
            sub = getattr(s, f.name)
            for g in f.message_type.fields:
                setattr(sub, g.name, 1)
        elif f.enum_type is not None:
            setattr(s, f.name, 1)
        else:
            setattr(s, f.name, 1)
    return s


class StateLayout:
    """The fixed byte layout of an encoded State, shared by the encoder and the column decoder."""

    def __init__(self) -> None:
        self.template = _template().SerializeToString()
        self.size = len(self.template)
        self.slots = {s.name: s for s in _slots(state_pb2.State.DESCRIPTOR, self.template, 0, self.size, 0, "")}
        # bytes that never change (tags, lengths) → a signature to recognise our layout
        fixed = np.ones(self.size, dtype=bool)
        for s in self.slots.values():
            fixed[s.offset : s.offset + np.dtype(s.dtype).itemsize * s.count] = False
        self.version_offset = self.slots["protocol_version"].offset  # one byte; checked by matches()
        self.fixed_mask = fixed
        self.fixed_bytes = np.frombuffer(self.template, dtype=np.uint8)[fixed].copy()
        #: prefix of one State inside a StateBatch (field 2, length-delimited)
        self.batch_item_prefix = b"\x12" + _varint(self.size)

    def matches(self, records: np.ndarray, versions: tuple[int, ...] = (PROTOCOL_VERSION,)) -> np.ndarray:
        """For an (N, size) uint8 array: which rows have exactly this layout, of one of ``versions``
        (a recording's: :data:`STORED_VERSIONS`). Shape (N,)."""
        same = np.all(records[:, self.fixed_mask] == self.fixed_bytes, axis=1)
        return same & np.isin(records[:, self.version_offset], versions)

    def columns(self, records: np.ndarray) -> dict[str, np.ndarray]:
        """Decode an (N, size) uint8 array of encoded States into columns (copies, aligned)."""
        records = np.ascontiguousarray(records)
        n = records.shape[0]
        out: dict[str, np.ndarray] = {}
        for name, s in self.slots.items():
            dt = np.dtype(s.dtype)
            if n == 0:  # no rows: a strided view into an empty buffer cannot start at the slot's offset
                view = np.zeros((0, s.count), dtype=dt)
            else:
                view = np.ndarray(
                    shape=(n, s.count), dtype=dt, buffer=records, offset=s.offset, strides=(self.size, dt.itemsize)
                )
            col = view.astype(dt.newbyteorder("="), copy=True)
            out[name] = col[:, 0] if (s.count == 1 and name not in STATE_ARRAYS) else col
        return out


LAYOUT = StateLayout()


class StateEncoder:
    """Encode State in place. Set fields through the typed views, then read :attr:`buffer`.

    >>> enc = StateEncoder(); enc.q[:] = q; enc.seq[0] = 12; data = enc.tobytes()
    """

    def __init__(self, layout: StateLayout = LAYOUT) -> None:
        self.layout = layout
        self.buffer = bytearray(layout.template)
        self.u8 = np.frombuffer(self.buffer, dtype=np.uint8)
        self.views: dict[str, np.ndarray] = {}
        for name, s in layout.slots.items():
            view = np.ndarray(shape=(s.count,), dtype=s.dtype, buffer=self.buffer, offset=s.offset)
            view[:] = 0
            self.views[name] = view
            setattr(self, name.replace(".", "_"), view)
        self.views["protocol_version"][0] = PROTOCOL_VERSION

    def tobytes(self) -> bytes:
        """The encoded State: a copy of the buffer, ``LAYOUT.size`` bytes."""
        return bytes(self.buffer)


def state_batch(records: np.ndarray) -> bytes:
    """Encode an (N, size) uint8 array of encoded States as one StateBatch, without re-encoding."""
    n = records.shape[0]
    prefix = np.frombuffer(LAYOUT.batch_item_prefix, dtype=np.uint8)
    body = np.empty((n, prefix.size + LAYOUT.size), dtype=np.uint8)
    body[:, : prefix.size] = prefix
    body[:, prefix.size :] = records
    head = bytes([0x08]) + _varint(PROTOCOL_VERSION)
    return head + body.tobytes()


def state_batch_records(data: bytes, *, what: str = "") -> np.ndarray:
    """Split a StateBatch into an (N, size) uint8 array of encoded States.

    Fast path for batches of fixed-layout States (as the server sends them); anything else goes
    through protobuf and is re-encoded into the layout. Raises CodecError like :func:`decode`.
    """
    head = bytes([0x08]) + _varint(PROTOCOL_VERSION)
    item = len(LAYOUT.batch_item_prefix) + LAYOUT.size
    body_len = len(data) - len(head)
    if data[: len(head)] == head and body_len >= 0 and body_len % item == 0:
        body = np.frombuffer(data, dtype=np.uint8, offset=len(head)).reshape(-1, item)
        prefix = np.frombuffer(LAYOUT.batch_item_prefix, dtype=np.uint8)
        records = body[:, len(prefix) :]
        if np.all(body[:, : len(prefix)] == prefix) and bool(np.all(LAYOUT.matches(records))):
            return records
    batch = decode(state_pb2.StateBatch, data, what=what)
    return states_to_records(list(batch.states))


def states_to_records(states: list[state_pb2.State]) -> np.ndarray:
    """Re-encode State messages (any field subset) into the fixed layout, (N, size) uint8."""
    enc = StateEncoder()
    out = np.empty((len(states), LAYOUT.size), dtype=np.uint8)
    for i, s in enumerate(states):
        for name, view in enc.views.items():
            if name == "protocol_version":
                continue
            if "." in name:
                outer, inner = name.split(".")
                view[0] = getattr(getattr(s, outer), inner)
            elif name in STATE_ARRAYS:
                values = getattr(s, name)
                view[:] = 0.0
                view[: len(values)] = values
            else:
                view[0] = getattr(s, name)
        out[i] = enc.u8
    return out


_SEQ_OFFSET = LAYOUT.slots["seq"].offset
_SEQ_PREFIX = LAYOUT.template[:_SEQ_OFFSET]  # the version and the tags before seq: the same in every record


def state_seq(data: bytes) -> int | None:
    """The ``seq`` of an encoded State in this side's fixed layout, read without decoding it (a client can
    keep the newest of a 1 kHz stream and decode only what it reads); None for any other bytes."""
    if len(data) != LAYOUT.size or data[:_SEQ_OFFSET] != _SEQ_PREFIX:
        return None
    return int.from_bytes(data[_SEQ_OFFSET:_SEQ_OFFSET + 8], "little")


_WALL_OFFSET = LAYOUT.slots["wall_time"].offset


def state_seq_and_wall_time(data: bytes) -> tuple[int, float]:
    """The ``seq`` and ``wall_time`` [s] of an encoded State: read in place from this side's fixed
    layout (its tags checked), decoded from any other encoding; raises CodecError for bytes that
    are no State."""
    seq = state_seq(data)
    if seq is not None:
        return seq, float(np.frombuffer(data, "<f8", 1, _WALL_OFFSET)[0])
    msg = decode(state_pb2.State, data, what="state")
    return msg.seq, msg.wall_time


def copy(msg: M) -> M:
    """A deep copy of ``msg`` (so that a network thread encodes its own, never a shared one)."""
    out = type(msg)()
    out.CopyFrom(msg)
    return out


def sim_state_reply(record: bytes | None) -> bytes:
    """An encoded ``SimReply`` carrying the fixed-layout State ``record`` (None: no state yet)."""
    msg = sim_pb2.SimReply()
    if record is not None:
        msg.state.CopyFrom(decode(state_pb2.State, record, what="state record"))
    return encode(msg)


def record_seqs(records: np.ndarray) -> np.ndarray:
    """The ``seq`` of each encoded State in an (N, size) uint8 array, shape (N,)."""
    slot = LAYOUT.slots["seq"]
    return np.ascontiguousarray(records[:, slot.offset : slot.offset + 8]).view("<u8")[:, 0].astype(np.uint64)


def state_columns(records: np.ndarray) -> dict[str, np.ndarray]:
    """Columns of an (N, size) uint8 array of encoded States (see :meth:`StateLayout.columns`)."""
    return LAYOUT.columns(records)


def state_from_record(record: np.ndarray | bytes) -> state_pb2.State:
    """Decode one fixed-layout State."""
    return decode(state_pb2.State, bytes(record))
