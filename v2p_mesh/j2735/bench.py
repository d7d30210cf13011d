"""``v2p bench codec``: microseconds per message, typed path next to raw asn1tools.

Three messages: (a) BSM core only, (b) BSM with VehicleSafetyExtensions (15 path-history
points + path prediction), (c) PSM with optionals. "raw" is what an asn1tools user does on
the same compiled module: encode the message dict, then the MessageFrame dict around it
(and the reverse, Part II content included); "typed" is ``encode_frame(msg)`` /
``decode_frame(data)``. Runs are interleaved and the best of N repeats is kept, so both
sides see the same machine state. Also ``peek`` against the full typed decode.
"""

from __future__ import annotations

import argparse
import functools
import time
from collections.abc import Callable, Sequence
from typing import Any

from v2p_mesh.argtypes import positive_int
from v2p_mesh.j2735.codec import PART_II_TYPES, J2735Codec, default_codec
from v2p_mesh.j2735.compiler import compile_modules
from v2p_mesh.j2735.messages import (
    AccelerationSet4Way,
    BasicSafetyMessage,
    BrakeSystemStatus,
    Message,
    PathHistory,
    PathHistoryPoint,
    PathPrediction,
    PersonalSafetyMessage,
    PositionalAccuracy,
    VehicleSafetyExtensions,
    VehicleSize,
)
from v2p_mesh.j2735.peek import peek


def sample_messages() -> dict[str, Message]:
    """The three benchmark messages (also handy as test fixtures)."""
    core = BasicSafetyMessage(
        msg_cnt=17, temp_id="0a1b2c3d", sec_mark_s=12.345, lat_deg=42.2931, lon_deg=-83.7108,
        elevation_m=251.3, accuracy=PositionalAccuracy(semi_major_m=1.5, semi_minor_m=1.0, orientation_deg=30.0),
        transmission="forwardGears", speed_mps=13.9, heading_deg=87.5, steering_angle_deg=-3.0,
        accel=AccelerationSet4Way(long_mps2=0.4, lat_mps2=-0.1, vert_mps2=0.0, yaw_rate_dps=1.25),
        brakes=BrakeSystemStatus(wheel_brakes=(), traction="off", abs="off", scs="on", brake_boost="off", aux_brakes="off"),
        size=VehicleSize(width_m=1.85, length_m=4.6),
    )  # fmt: skip
    points = tuple(
        PathHistoryPoint(
            lat_offset_deg=-0.00002 * i,
            lon_offset_deg=-0.00003 * i,
            elevation_offset_m=-0.1 * i,
            time_offset_s=0.3 * i,
            speed_mps=13.5,
            heading_deg=87.0,
        )  # fmt: skip
        for i in range(1, 16)
    )
    vse = VehicleSafetyExtensions(
        path_history=PathHistory(points=points),
        path_prediction=PathPrediction(radius_m=None, confidence_pct=90.0),
    )
    full = msgspec_replace(core, part_ii=(vse,))
    psm = PersonalSafetyMessage(
        basic_type="aPEDESTRIAN", sec_mark_s=3.2, msg_cnt=5, temp_id="cafe0001", lat_deg=42.29301,
        lon_deg=-83.71001, elevation_m=250.0, accuracy=PositionalAccuracy(semi_major_m=3.0, semi_minor_m=2.0, orientation_deg=0.0),
        speed_mps=1.4, heading_deg=180.0, accel=AccelerationSet4Way(long_mps2=0.1, lat_mps2=0.0, vert_mps2=None, yaw_rate_dps=0.0),
        path_history=PathHistory(points=points[:5]), path_prediction=PathPrediction(radius_m=None, confidence_pct=50.0),
        propulsion=("human", "onFoot"), use_state=("listeningToAudio",), cross_request=False, cross_state=True,
        cluster_size="small", cluster_radius_m=3, attachment="stroller", attachment_radius_m=0.8,
    )  # fmt: skip
    return {"bsm-core": core, "bsm-partII": full, "psm": psm}


def msgspec_replace(msg: Any, **changes: Any) -> Any:
    import msgspec

    return msgspec.structs.replace(msg, **changes)


def _best(fn: Callable[[], object], number: int) -> float:
    t0 = time.perf_counter()
    for _ in range(number):
        fn()
    return (time.perf_counter() - t0) / number * 1e6


class _Raw:
    """Plain asn1tools on the codec's compiled module: dicts in, dicts out."""

    def __init__(self) -> None:
        m = compile_modules()["V2P-J2735"]
        self.frame = m["MessageFrame"]
        self.types = {20: m["BasicSafetyMessage"], 32: m["PersonalSafetyMessage"]}
        self.parts = {pid: m[name] for pid, name in PART_II_TYPES.items()}

    def encode(self, msg_id: int, value: dict[str, Any]) -> bytes:
        if "partII" in value:
            value = dict(value)
            value["partII"] = [
                {
                    "partII-Id": p["partII-Id"],
                    "partII-Value": self.parts[p["partII-Id"]].encode(p["partII-Value"]),
                }
                for p in value["partII"]
            ]
        return bytes(
            self.frame.encode(
                {"messageId": msg_id, "value": bytes(self.types[msg_id].encode(value))}
            )
        )

    def decode(self, data: bytes) -> dict[str, Any]:
        frame = self.frame.decode(data)
        value = self.types[frame["messageId"]].decode(frame["value"])
        for p in value.get("partII", ()):
            p["partII-Value"] = self.parts[p["partII-Id"]].decode(p["partII-Value"])
        return value


def run(number: int, repeat: int, codec: J2735Codec | None = None) -> list[dict[str, Any]]:
    """One row per message: us/msg for raw and typed encode and decode, peek vs full decode."""
    codec = codec or default_codec()
    slow = J2735Codec()
    slow.fast_encoder = False  # the typed classes through asn1tools, as the target measures
    raw = _Raw()
    rows = []
    for name, msg in sample_messages().items():
        data = codec.encode_frame(msg)
        frame = codec.decode_frame_dict(data)
        value = frame["value"]
        msg_id = frame["messageId"]
        assert raw.encode(msg_id, value) == data
        cases: dict[str, Callable[[], object]] = {
            "raw_encode": functools.partial(raw.encode, msg_id, value),
            "typed_encode": functools.partial(slow.encode_frame, msg),
            "fast_encode": functools.partial(codec.encode_frame, msg),
            "raw_decode": functools.partial(raw.decode, data),
            "typed_decode": functools.partial(codec.decode_frame, data),
            "peek": functools.partial(peek, data),
        }
        best = {k: float("inf") for k in cases}
        for _ in range(repeat):
            for key, fn in cases.items():
                best[key] = min(best[key], _best(fn, number))
        best["bytes"] = len(data)
        rows.append({"message": name, **best})
    return rows


def main(argv: Sequence[str]) -> int:
    parser = argparse.ArgumentParser(prog="v2p bench codec", description=__doc__.splitlines()[0])
    parser.add_argument("--number", type=positive_int, default=300, help="calls per timing (default 300)")
    parser.add_argument(
        "--repeat", type=positive_int, default=7, help="timings per case, best kept (default 7)"
    )
    args = parser.parse_args(list(argv))
    rows = run(args.number, args.repeat)
    print("us per message; 'typed' = the typed classes through asn1tools, 'fast' = the typed classes "
          "through the hand-written encoder devices use")
    print(f"{'message':<11} {'bytes':>5} | {'encode us raw':>13} {'typed':>7} {'ratio':>6} {'fast':>6} | "
          f"{'decode us raw':>13} {'typed':>7} {'ratio':>6} | {'peek us':>7} {'x faster':>8}")  # fmt: skip
    for r in rows:
        print(
            f"{r['message']:<11} {r['bytes']:>5} | {r['raw_encode']:>13.1f} {r['typed_encode']:>7.1f} "
            f"{r['typed_encode'] / r['raw_encode']:>6.2f} {r['fast_encode']:>6.1f} | {r['raw_decode']:>13.1f} "
            f"{r['typed_decode']:>7.1f} {r['typed_decode'] / r['raw_decode']:>6.2f} | {r['peek']:>7.2f} "
            f"{r['typed_decode'] / r['peek']:>8.0f}"
        )
    return 0
