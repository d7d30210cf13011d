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
    """``receivers`` and ``senders`` are device ids joined as ``"\\nid1\\nid2\\n"``: a
    receiver finds its row with one string search instead of decoding hundreds of ids."""

    shaper: str
    t_ns: int
    receivers: str
    senders: str
    meta: bytes
    frames: bytes
    mask: bytes
    cbp_t_s: list[float] = []
    cbp: bytes = b""


def join_ids(ids: list[str]) -> str:
    return "\n" + "\n".join(ids) + "\n" if ids else "\n"


def split_ids(joined: str) -> list[str]:
    return joined[1:-1].split("\n") if len(joined) > 1 else []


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
        receivers=join_ids(receivers),
        senders=join_ids(senders),
        meta=meta.astype(FRAME_DTYPE, copy=False).tobytes(),
        frames=frames,
        mask=packed.tobytes(),
        cbp_t_s=list(cbp_t_s or []),
        cbp=(cbp.astype("<f4").tobytes() if cbp is not None else b""),
    )
    return _dl_enc.encode(d)


class Received:
    """What one receiver got out of one delivery."""

    __slots__ = ("t_ns", "meta", "frames", "cbp", "_senders_joined", "_senders")

    def __init__(self, t_ns: int, meta: np.ndarray, senders: str | list[str], frames: bytes,
                 cbp: list[tuple[float, float]]) -> None:
        self.t_ns = t_ns
        self.meta = meta  # FRAME_DTYPE rows of the frames this receiver received
        self.frames = frames
        self.cbp = cbp  # (interval start s, busy fraction)
        self._senders_joined = senders if isinstance(senders, str) else None
        self._senders = None if isinstance(senders, str) else list(senders)

    @property
    def senders(self) -> list[str]:
        """Sender ids, indexed by the ``sender`` column (split on first use only)."""
        if self._senders is None:
            self._senders = split_ids(self._senders_joined or "\n")
        return self._senders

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


def receiver_row(d: Delivery, device_id: str) -> int:
    """The receiver's row in ``d`` (-1 when it is not in it)."""
    pos = d.receivers.find("\n" + device_id + "\n")
    return -1 if pos < 0 else d.receivers.count("\n", 0, pos)


def for_receiver(d: Delivery, device_id: str, row_hint: int = -1) -> tuple[Received | None, int]:
    """Extract one receiver's frames; returns (None, -1) when the receiver is not in it.
    (``row_hint`` is accepted for callers that keep one; the string search is already
    cheaper than checking it.)"""
    row = receiver_row(d, device_id)
    if row < 0:
        return None, -1
    meta = np.frombuffer(d.meta, dtype=FRAME_DTYPE)
    n = len(meta)
    if n:
        width = (n + 7) // 8
        packed = np.frombuffer(d.mask, dtype=np.uint8, count=width, offset=row * width)
        bits = np.unpackbits(packed, count=n, bitorder="little").view(bool)
        mine = meta[bits]
    else:
        mine = meta
    cbp: list[tuple[float, float]] = []
    if d.cbp_t_s:
        n_rows = d.receivers.count("\n") - 1
        table = np.frombuffer(d.cbp, dtype="<f4").reshape(len(d.cbp_t_s), n_rows)
        col = table[:, row].tolist()
        cbp = list(zip(d.cbp_t_s, col, strict=True))
    return Received(d.t_ns, mine, d.senders, d.frames, cbp), row
