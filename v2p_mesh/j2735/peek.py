"""Read a frame's identity, position, speed and heading without decoding the whole frame.

For receivers that hear thousands of PSMs per second and only need where things are: a
hand-written UPER bit reader over the leading fields. BSMcoreData has no optional fields
and no extension marker, so its fields sit at fixed bit offsets after the MessageFrame
header; a PSM starts with its extension bit and the 18-bit presence bitmap of its optional
fields, then the fixed fields in order (only Position3D's elevation bit moves anything).
Agrees with the full decode (tests check every sample); frames the fast path does not
cover (MessageFrame extension bit set, lengths of 16 K and more) fall back to it.
"""

from __future__ import annotations

import msgspec

from v2p_mesh.errors import CodecError

_PSM_TYPES = ("unavailable", "aPEDESTRIAN", "aPEDALCYCLIST", "aPUBLICSAFETYWORKER", "anANIMAL")


class Peek(msgspec.Struct, frozen=True, kw_only=True):
    msg_id: int  # 20 BSM, 32 PSM
    temp_id: str  # TemporaryID, 8 hex digits
    msg_cnt: int
    sec_mark_s: float | None
    lat_deg: float | None
    lon_deg: float | None
    speed_mps: float | None
    heading_deg: float | None
    basic_type: str | None = None  # PSM only; None for a BSM or an unavailable type


def _sec(v: int) -> float | None:
    return None if v == 65535 else v / 1000


def peek(frame: bytes) -> Peek:
    """The leading fields of a BSM or PSM MessageFrame; ``CodecError`` if it has none."""
    n = len(frame)
    if n < 3:
        raise CodecError(f"MessageFrame: truncated, {n} bytes")
    b0 = frame[0]
    length, offset = frame[2], 3
    if b0 & 0x80 or (length & 0xC0) == 0xC0:
        return _peek_slow(frame)
    if length & 0x80:
        if n < 4:
            raise CodecError(f"MessageFrame: truncated, {n} bytes")
        length, offset = ((length & 0x3F) << 8) | frame[3], 4
    msg_id = (b0 << 8) | frame[1]
    payload = frame[offset : offset + length]
    if msg_id == 20:
        need = 25  # 200 bits: ext, 2 presence bits, msgCnt .. heading
        if len(payload) < need:
            raise CodecError(f"BasicSafetyMessage: truncated, {len(payload)} bytes")
        v = int.from_bytes(payload[:need], "big")
        # bit b (from the start) of a 200-bit value is at shift 199 - b
        lat = (v >> 111) & 0x7FFFFFFF
        lon = (v >> 79) & 0xFFFFFFFF
        lat_raw = lat - 900000000
        lon_raw = lon - 1799999999
        speed = (v >> 15) & 0x1FFF
        heading = v & 0x7FFF
        return Peek(
            msg_id=20,
            temp_id=((v >> 158) & 0xFFFFFFFF).to_bytes(4, "big").hex(),
            msg_cnt=(v >> 190) & 0x7F,
            sec_mark_s=_sec((v >> 142) & 0xFFFF),
            lat_deg=None if lat_raw == 900000001 else lat_raw / 1e7,
            lon_deg=None if lon_raw == 1800000001 else lon_raw / 1e7,
            speed_mps=None if speed == 8191 else speed / 50,
            heading_deg=None if heading == 28800 else heading / 80,
        )
    if msg_id == 32:
        need = 32  # up to 244 bits with elevation and a non-root basicType
        total = 8 * min(need, len(payload))
        v = int.from_bytes(payload[:need], "big")
        pos = 19  # extension bit + 18 presence bits

        def take(bits: int) -> int:
            nonlocal pos
            if pos + bits > total:
                raise CodecError("PersonalSafetyMessage: truncated")
            pos += bits
            return (v >> (total - pos)) & ((1 << bits) - 1)

        if take(1):
            # basicType outside the root (a later edition's value): a normally small number
            if take(1):
                take(8 * take(8))
            else:
                take(6)
            basic_type = None
        else:
            index = take(3)
            if index >= len(_PSM_TYPES):
                raise CodecError(f"PersonalSafetyMessage.basicType: index {index} is outside 0..4")
            basic_type = None if index == 0 else _PSM_TYPES[index]
        sec = take(16)
        cnt = take(7)
        tid = take(32)
        pos_ext, has_elev, _has_reg = take(1), take(1), take(1)
        del pos_ext
        lat_raw = take(31) - 900000000
        lon_raw = take(32) - 1799999999
        if has_elev:
            take(16)
        take(32)  # accuracy
        speed = take(13)
        heading = take(15)
        return Peek(
            msg_id=32,
            temp_id=tid.to_bytes(4, "big").hex(),
            msg_cnt=cnt,
            sec_mark_s=_sec(sec),
            lat_deg=None if lat_raw == 900000001 else lat_raw / 1e7,
            lon_deg=None if lon_raw == 1800000001 else lon_raw / 1e7,
            speed_mps=None if speed == 8191 else speed / 50,
            heading_deg=None if heading == 28800 else heading / 80,
            basic_type=basic_type,
        )
    raise CodecError(f"MessageFrame.messageId: {msg_id} is not a BSM (20) or PSM (32)")


def _peek_slow(frame: bytes) -> Peek:
    from v2p_mesh.j2735.codec import default_codec
    from v2p_mesh.j2735.messages import BasicSafetyMessage

    msg = default_codec().decode_frame(frame, allow_trailing=True)
    return Peek(
        msg_id=msg.msg_id,
        temp_id=msg.temp_id,
        msg_cnt=msg.msg_cnt,
        sec_mark_s=msg.sec_mark_s,
        lat_deg=msg.lat_deg,
        lon_deg=msg.lon_deg,
        speed_mps=msg.speed_mps,
        heading_deg=msg.heading_deg,
        basic_type=None if isinstance(msg, BasicSafetyMessage) else msg.basic_type,
    )
