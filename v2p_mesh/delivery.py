"""Wire formats between devices and the shaper (pure, no Zenoh).

* ``TxHeader``: the attachment of a transmission (payload = the J2735 frame bytes, exactly
  as sent). It carries what the emulator needs and the radio would know: the sender's
  true position in the scenario frame (for propagation), its transmit power, its kind.
* ``Delivery``: what the shaper publishes on a receiver key every quantum. One delivery
  carries a table of frames (their bytes concatenated, plus one metadata row per frame as a
  numpy structured array) and a bit mask per receiver row saying which frames that
  receiver got. A per-receiver key carries one row; a per-cell key carries every receiver
  of the cell, so the message rate through the router stays bounded (the arithmetic of
  issue 3: hundreds of receivers x thousands of frames/s cannot be one sample per frame).
  The metadata rows hold the position and speed already inside each frame (read by the
  shaper with ``j2735.peek``), so a receiver can filter thousands of PSMs with one numpy
  expression and decode in full only those its modules need.
* ``Presence``: a silent device's true position, so the shaper can deliver to listen-only
  phones (not a radio message: nothing is transmitted).
"""

from __future__ import annotations

from dataclasses import dataclass

import msgspec
import numpy as np

from v2p_mesh.errors import CodecError

KIND_CODES = {"vehicle": 0, "phone": 1}
KIND_NAMES = {v: k for k, v in KIND_CODES.items()}

FRAME_DTYPE = np.dtype(
    [
        ("sender", "<u4"),  # index into Delivery.senders
        ("kind", "u1"),  # KIND_CODES
        ("msg_id", "u1"),  # DSRCmsgID (20 BSM, 32 PSM)
        ("t_tx_ns", "<i8"),  # when the sender handed the frame to its radio (wall clock)
        ("model_latency_us", "<u4"),  # MAC access + airtime + base (+ jitter)
        ("lat_deg", "<f8"),  # as reported in the frame (nan when unavailable)
        ("lon_deg", "<f8"),
        ("speed_mps", "<f4"),
        ("heading_deg", "<f4"),
        ("offset", "<u4"),  # into Delivery.frames
        ("length", "<u2"),
    ]
)


class TxHeader(msgspec.Struct, array_like=True, frozen=True):
    t_ns: int
    e_m: float
    n_m: float
    tx_dbm: float
    kind: str  # "vehicle" | "phone"
    seq: int = 0


class Presence(msgspec.Struct, array_like=True, frozen=True):
    t_ns: int
    e_m: float
    n_m: float
    kind: str
    transmitting: bool = False


class Delivery(msgspec.Struct, array_like=True):
    shaper: str
    t_ns: int
    receivers: list[str]
    senders: list[str]
    meta: bytes
    frames: bytes
    mask: bytes
    cbp_t_s: list[float] = []
    cbp: bytes = b""


_tx_enc = msgspec.msgpack.Encoder()
_tx_dec = msgspec.msgpack.Decoder(TxHeader)
_pr_dec = msgspec.msgpack.Decoder(Presence)
_dl_enc = msgspec.msgpack.Encoder()
_dl_dec = msgspec.msgpack.Decoder(Delivery)


def encode_tx_header(h: TxHeader) -> bytes:
    return _tx_enc.encode(h)


def decode_tx_header(data: bytes) -> TxHeader:
    try:
        return _tx_dec.decode(data)
    except msgspec.DecodeError as exc:
        raise CodecError(f"transmission header: {exc}") from exc


def encode_presence(p: Presence) -> bytes:
    return _tx_enc.encode(p)


def decode_presence(data: bytes) -> Presence:
    try:
        return _pr_dec.decode(data)
    except msgspec.DecodeError as exc:
        raise CodecError(f"presence: {exc}") from exc


def build_delivery(
    shaper: str,
    t_ns: int,
    receivers: list[str],
    senders: list[str],
    meta: np.ndarray,
    frames: bytes,
    mask: np.ndarray,
    cbp_t_s: list[float] | None = None,
    cbp: np.ndarray | None = None,
) -> bytes:
    """``mask`` is bool [len(receivers), len(meta)]; ``cbp`` float [len(cbp_t_s), len(receivers)]."""
    if mask.shape != (len(receivers), len(meta)):
        raise ValueError(f"mask shape {mask.shape} != ({len(receivers)}, {len(meta)})")
    packed = np.packbits(mask, axis=1, bitorder="little") if len(meta) else np.zeros((len(receivers), 0), np.uint8)
    d = Delivery(
        shaper=shaper,
        t_ns=t_ns,
        receivers=receivers,
        senders=senders,
        meta=meta.astype(FRAME_DTYPE, copy=False).tobytes(),
        frames=frames,
        mask=packed.tobytes(),
        cbp_t_s=list(cbp_t_s or []),
        cbp=(cbp.astype("<f4").tobytes() if cbp is not None else b""),
    )
    return _dl_enc.encode(d)


@dataclass(frozen=True)
class Received:
    """What one receiver got out of one delivery."""

    t_ns: int
    meta: np.ndarray  # FRAME_DTYPE rows of the frames this receiver received
    senders: list[str]
    frames: bytes
    cbp: list[tuple[float, float]]  # (interval start s, busy fraction)

    def frame(self, i: int) -> bytes:
        row = self.meta[i]
        off = int(row["offset"])
        return self.frames[off : off + int(row["length"])]

    def sender(self, i: int) -> str:
        return self.senders[int(self.meta[i]["sender"])]


def decode_delivery(data: bytes) -> Delivery:
    try:
        return _dl_dec.decode(data)
    except msgspec.DecodeError as exc:
        raise CodecError(f"delivery: {exc}") from exc


def for_receiver(d: Delivery, device_id: str, row_hint: int = -1) -> tuple[Received | None, int]:
    """Extract one receiver's frames; returns (None, -1) when the receiver is not in it.

    ``row_hint`` is the row this receiver had last time (the shaper keeps rows stable),
    so the common case is O(1) instead of a search through every receiver id.
    """
    rows = d.receivers
    if 0 <= row_hint < len(rows) and rows[row_hint] == device_id:
        row = row_hint
    else:
        try:
            row = rows.index(device_id)
        except ValueError:
            return None, -1
    meta = np.frombuffer(d.meta, dtype=FRAME_DTYPE)
    n = len(meta)
    if n:
        width = (n + 7) // 8
        packed = np.frombuffer(d.mask, dtype=np.uint8, count=width, offset=row * width)
        bits = np.unpackbits(packed, count=n, bitorder="little").astype(bool)
        mine = meta[bits]
    else:
        mine = meta
    cbp: list[tuple[float, float]] = []
    if d.cbp_t_s:
        table = np.frombuffer(d.cbp, dtype="<f4").reshape(len(d.cbp_t_s), len(rows))
        cbp = [(t, float(table[k, row])) for k, t in enumerate(d.cbp_t_s)]
    return Received(d.t_ns, mine, d.senders, d.frames, cbp), row
