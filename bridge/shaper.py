"""``v2p shaper``: the air between devices.

Devices publish what they transmit on ``v2p/tx/<cell>/<msg>/<id>``; the shaper listens to
the cells it owns plus every cell within the channel's maximum range, feeds each
transmission to the pure channel engine (``v2p_mesh.air.Air``: MAC access, airtime,
propagation, fading, interference, half duplex, CBP), and delivers what each receiver
heard, when it would have heard it, on the receiver keys, batched per quantum. The frame
bytes delivered are the bytes sent. Several shapers can split the cells between them
(``--cells``): each one delivers to the receivers in its own cells.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from v2p_mesh import keys
from v2p_mesh.delivery import (
    FRAME_DTYPE,
    KIND_CODES,
    build_delivery,
    decode_presence,
    decode_tx_header,
)
from v2p_mesh.errors import V2PError
from v2p_mesh.transport import Sample, Transport


@dataclass
class FrameRec:
    sender_id: str
    kind: int
    msg_id: int
    t_tx_ns: int
    frame: bytes
    lat_deg: float
    lon_deg: float
    speed_mps: float
    heading_deg: float
    latency_us: int = 0


@dataclass
class ShaperStats:
    tx_received: int = 0
    tx_late: int = 0
    tx_malformed: int = 0
    deliveries_published: int = 0
    frames_delivered: int = 0
    presence: int = 0
    loop_overruns: int = 0
    busy_s: float = 0.0
    loops: int = 0


def max_range_m(cfg: Any) -> float:
    """The farthest distance at which the loudest sender, on its luckiest fade, is heard."""
    from v2p_mesh import channel

    if cfg.model == "disc":
        return float(cfg.range_m)
    budget = max(cfg.tx_power_vehicle_dbm, cfg.tx_power_phone_dbm) + channel.fading_cap_db(cfg) - channel.effective_sensitivity_dbm(cfg)
    lo, hi = 1.0, 100_000.0
    for _ in range(60):
        mid = (lo * hi) ** 0.5
        loss = float(np.asarray(channel.path_loss_db(np.array([mid]), cfg))[0])
        lo, hi = (mid, hi) if loss < budget else (lo, mid)
    return hi


class Shaper:
    """The shaper's logic on a transport; ``step(now_ns)`` does one quantum of work."""

    def __init__(self, scenario: Any, transport: Transport, name: str, run_id: str,
                 cells: set[str] | None = None, hold_ms: float = 3.0) -> None:
        from v2p_mesh.air import Air
        from v2p_mesh.channel_metrics import ChannelMetrics

        self.scenario = scenario
        self.cfg = scenario.channel
        self.transport = transport
        self.name = name
        self.run_id = run_id
        self.cells = cells  # None = every cell
        self.hold_ns = int(hold_ms * 1e6)
        self.quantum_ns = int(self.cfg.quantum_ms * 1e6)
        rng = np.random.default_rng(np.random.SeedSequence([scenario.seed, 0x5A4E, sum(map(ord, name))]))
        self.air = Air(self.cfg, rng)
        self.metrics = ChannelMetrics(self.cfg)
        self.stats = ShaperStats()
        self.start_ns: int | None = None
        self._last_until_s = 0.0
        self._next_ref = 0
        self._frames: dict[int, FrameRec] = {}
        # pairs waiting for their delivery time: frame ref, receiver index, due (wall ns)
        self._p_ref = np.zeros(0, dtype=np.int64)
        self._p_rx = np.zeros(0, dtype=np.int64)
        self._p_due = np.zeros(0, dtype=np.int64)
        self._cbp_pending: list[tuple[float, np.ndarray]] = []
        self._roster_dirty = True
        self._cells_list: list[str] = []
        self._dev_cell = np.full(1, -1, dtype=np.int64)
        self._dev_row = np.full(1, -1, dtype=np.int64)
        self._ids: list[str] = []  # device index -> id
        self._kinds: list[str] = []
        self._cell_of: dict[int, str] = {}
        self._rows: dict[str, list[int]] = {}  # owned cell -> device indices in row order
        self._subs = self._subscribe()
        self._ctl = transport.subscribe(keys.control_key(run_id), capacity=64)
        self.stopped = False

    # -- subscriptions ---------------------------------------------------------------------
    def _listen_cells(self) -> list[str] | None:
        if self.cells is None:
            return None
        from v2p_mesh import geohash

        reach = max_range_m(self.cfg)
        out: set[str] = set()
        for cell in self.cells:
            lat0, lat1, lon0, lon1 = geohash.bounds(cell)
            lat, lon = (lat0 + lat1) / 2, (lon0 + lon1) / 2
            half_diag = 0.5 * float(np.hypot((lat1 - lat0) * 111_320, (lon1 - lon0) * 111_320 * np.cos(np.radians(lat))))
            out |= geohash.cells_in_disc(lat, lon, reach + half_diag, len(cell))
        return sorted(out)

    def _subscribe(self) -> list[Any]:
        cells = self._listen_cells()
        if cells is None:
            return [self.transport.subscribe(keys.TX_SELECTOR, capacity=200_000),
                    self.transport.subscribe(keys.PRESENCE_SELECTOR, capacity=200_000)]
        subs = []
        for c in cells:
            subs.append(self.transport.subscribe(keys.tx_cell_selector(c), capacity=100_000))
            subs.append(self.transport.subscribe(keys.presence_selector(c), capacity=100_000))
        return subs

    def owns(self, cell: str) -> bool:
        return self.cells is None or any(cell.startswith(c) for c in self.cells)

    # -- input -------------------------------------------------------------------------------
    def _device(self, device_id: str, kind: str) -> int:
        idx = self.air.ensure_device(device_id, kind)
        while len(self._ids) <= idx:
            self._ids.append("")
            self._kinds.append("")
        self._ids[idx] = device_id
        self._kinds[idx] = kind
        return idx

    def _set_cell(self, idx: int, cell: str) -> None:
        if self._cell_of.get(idx) != cell:
            self._cell_of[idx] = cell
            self._roster_dirty = True

    def poll_control(self) -> None:
        for s in self._ctl.drain():
            try:
                msg = json.loads(s.payload)
            except ValueError:
                continue
            if msg.get("cmd") == "start" and self.start_ns is None:
                self.start_ns = int(msg["start_ns"])
            elif msg.get("cmd") == "stop":
                self.stopped = True

    def _ingest(self, samples: list[Sample]) -> list[Any]:
        from v2p_mesh.air import Tx
        from v2p_mesh.j2735.peek import peek
        from v2p_mesh.phy import mpdu_bytes

        assert self.start_ns is not None
        txs = []
        for s in samples:
            parts = s.key.split("/")
            if len(parts) == 4 and parts[1] == "presence":
                try:
                    p = decode_presence(s.payload)
                except V2PError:
                    self.stats.tx_malformed += 1
                    continue
                idx = self._device(parts[3], p.kind)
                self.air.set_position(idx, p.e_m, p.n_m)
                self._set_cell(idx, parts[2])
                self.stats.presence += 1
                continue
            if len(parts) != 5 or s.attachment is None:
                self.stats.tx_malformed += 1
                continue
            _, _, cell, _msg, dev = parts
            try:
                h = decode_tx_header(s.attachment)
                pk = peek(s.payload)
            except V2PError:
                self.stats.tx_malformed += 1
                continue
            idx = self._device(dev, h.kind)
            self.air.set_position(idx, h.e_m, h.n_m)
            self._set_cell(idx, cell)
            t_ready = (h.t_ns - self.start_ns) / 1e9
            ref = self._next_ref
            self._next_ref += 1
            self._frames[ref] = FrameRec(
                dev, KIND_CODES.get(h.kind, 1), pk.msg_id, h.t_ns, s.payload,
                pk.lat_deg if pk.lat_deg is not None else float("nan"),
                pk.lon_deg if pk.lon_deg is not None else float("nan"),
                pk.speed_mps if pk.speed_mps is not None else float("nan"),
                pk.heading_deg if pk.heading_deg is not None else float("nan"),
            )
            txs.append(Tx(sender=idx, t_ready_s=t_ready, mpdu_bytes=int(mpdu_bytes(len(s.payload), self.cfg)),
                          tx_dbm=h.tx_dbm, e_m=h.e_m, n_m=h.n_m, ref=ref))
            self.stats.tx_received += 1
        txs.sort(key=lambda t: t.t_ready_s)
        return self._place_late(txs)

    def _place_late(self, txs: list[Any]) -> list[Any]:
        """Frames that reach the shaper after their window was resolved (the machine fell
        behind) go on the air in the open window, in their order and spread over it as they
        were spread in time, not stacked on one instant (which would manufacture collisions)."""
        cut = self._last_until_s
        late = [t for t in txs if t.t_ready_s < cut]
        if not late:
            return txs
        self.stats.tx_late += len(late)
        span = max(late[-1].t_ready_s - late[0].t_ready_s, 1e-9)
        width = max(self.quantum_ns / 1e9, 1e-3)
        t0 = late[0].t_ready_s
        placed = [t._replace(t_ready_s=cut + min(width, (t.t_ready_s - t0) * width / span) * 0.999) for t in late]
        return sorted(placed + [t for t in txs if t.t_ready_s >= cut], key=lambda t: t.t_ready_s)

    # -- one quantum -------------------------------------------------------------------------
    def step(self, now_ns: int) -> None:
        self.poll_control()
        if self.start_ns is None:
            for sub in self._subs:
                sub.drain()  # nothing is on the air before tick 0
            return
        t0 = time.perf_counter()
        samples: list[Sample] = []
        for sub in self._subs:
            samples.extend(sub.drain())
        txs = self._ingest(samples)
        until_s = max(self._last_until_s, (now_ns - self.hold_ns - self.start_ns) / 1e9)
        res = self.air.resolve(txs, until_s)
        self._last_until_s = until_s
        self.metrics.add(res, self._kinds, self._ids, receivers=self._owned_mask(res.n_devices))
        self._schedule(res)
        self._collect_cbp(res)
        self._flush(now_ns)
        self.stats.busy_s += time.perf_counter() - t0
        self.stats.loops += 1

    def _owned_mask(self, n: int) -> np.ndarray | None:
        if self.cells is None:
            return None
        self._ensure_roster()
        return self._dev_cell[:n] >= 0

    # -- who receives where: rows of each owned cell, kept stable between deliveries -------
    def _ensure_roster(self) -> None:
        if not self._roster_dirty:
            return
        self._roster_dirty = False
        n = len(self._ids)
        self._dev_cell = np.full(max(n, 1), -1, dtype=np.int64)
        self._dev_row = np.full(max(n, 1), -1, dtype=np.int64)
        members: dict[str, set[int]] = defaultdict(set)
        for idx, cell in self._cell_of.items():
            if self.owns(cell):
                members[cell].add(idx)
        self._cells_list = sorted(members)
        rows: dict[str, list[int]] = {}
        for code, cell in enumerate(self._cells_list):
            keep = [i for i in self._rows.get(cell, []) if i in members[cell]]
            kept = set(keep)
            keep.extend(sorted(members[cell] - kept))
            rows[cell] = keep
            self._dev_cell[keep] = code
            self._dev_row[keep] = np.arange(len(keep))
        self._rows = rows

    def _schedule(self, res: Any) -> None:
        """Queue every received (frame, receiver) pair for delivery at t_tx + latency."""
        for ref in res.queue_dropped_ref:
            self._frames.pop(int(ref), None)
        refs = np.asarray(res.delivery_ref, dtype=np.int64)
        delivered = set(np.unique(refs).tolist()) if len(refs) else set()
        for ref in np.asarray(res.frame_ref).tolist():
            if ref not in delivered:  # resolved, heard by nobody
                self._frames.pop(int(ref), None)
        if len(refs) == 0:
            return
        rx = np.asarray(res.delivery_receiver, dtype=np.int64)
        lat = np.asarray(res.delivery_latency_s, dtype=np.float64)
        order = np.argsort(refs, kind="stable")
        refs, rx, lat = refs[order], rx[order], lat[order]
        starts = np.r_[0, np.flatnonzero(np.diff(refs)) + 1]
        frame_lat = np.minimum.reduceat(lat, starts)
        t_tx = np.empty(len(starts), dtype=np.int64)
        for k, (ref, fl) in enumerate(zip(refs[starts].tolist(), frame_lat.tolist(), strict=False)):
            rec = self._frames[ref]
            rec.latency_us = int(fl * 1e6)
            t_tx[k] = rec.t_tx_ns
        due = np.repeat(t_tx, np.diff(np.r_[starts, len(refs)])) + (lat * 1e9).astype(np.int64)
        self._p_ref = np.concatenate([self._p_ref, refs])
        self._p_rx = np.concatenate([self._p_rx, rx])
        self._p_due = np.concatenate([self._p_due, due])

    def _collect_cbp(self, res: Any) -> None:
        for k, t_s in enumerate(np.asarray(res.cbp_interval_start_s).tolist()):
            self._cbp_pending.append((float(t_s), np.asarray(res.cbp[k], dtype=np.float32)))

    def _flush(self, now_ns: int) -> None:
        horizon = now_ns  # never before its modelled time: late by up to one quantum instead
        sel = self._p_due <= horizon
        cbp = self._cbp_pending
        if not sel.any() and not cbp:
            return
        refs, rx = self._p_ref[sel], self._p_rx[sel]
        keep = ~sel
        self._p_ref, self._p_rx, self._p_due = self._p_ref[keep], self._p_rx[keep], self._p_due[keep]
        self._cbp_pending = []
        self._ensure_roster()
        n_dev = len(self._dev_cell)
        ok = rx < n_dev
        refs, rx = refs[ok], rx[ok]
        codes = self._dev_cell[rx]
        owned = codes >= 0
        refs, rx, codes = refs[owned], rx[owned], codes[owned]
        cells_with_cbp = range(len(self._cells_list)) if cbp else []
        for code in sorted(set(np.unique(codes).tolist()) | set(cells_with_cbp)):
            part = codes == code
            self._publish_cell(self._cells_list[code], refs[part], rx[part], cbp, now_ns)
        still = set(np.unique(self._p_ref).tolist())
        for ref in np.unique(refs).tolist():
            if ref not in still:
                self._frames.pop(ref, None)

    def _publish_cell(self, cell: str, refs: np.ndarray, rx: np.ndarray,
                      cbp: list[tuple[float, np.ndarray]], now_ns: int) -> None:
        row_idx = self._rows.get(cell, [])
        if not row_idx:
            return
        rows = [self._ids[i] for i in row_idx]
        uniq, col = np.unique(refs, return_inverse=True)
        uniq_list = [r for r in uniq.tolist()]
        meta = np.zeros(len(uniq_list), dtype=FRAME_DTYPE)
        senders: list[str] = []
        sender_idx: dict[str, int] = {}
        chunks: list[bytes] = []
        offset = 0
        for j, ref in enumerate(uniq_list):
            rec = self._frames[ref]
            si = sender_idx.get(rec.sender_id)
            if si is None:
                si = sender_idx[rec.sender_id] = len(senders)
                senders.append(rec.sender_id)
            meta[j] = (si, rec.kind, rec.msg_id, rec.t_tx_ns, rec.latency_us, rec.lat_deg, rec.lon_deg,
                       rec.speed_mps, rec.heading_deg, offset, len(rec.frame))
            chunks.append(rec.frame)
            offset += len(rec.frame)
        mask = np.zeros((len(rows), len(uniq_list)), dtype=bool)
        if len(refs):
            mask[self._dev_row[rx], col] = True
        cbp_t = [t for t, _row in cbp]
        cbp_tab = None
        if cbp:
            ridx = np.asarray(row_idx)
            cbp_tab = np.full((len(cbp), len(rows)), np.nan, dtype=np.float32)
            for a, (_t, vals) in enumerate(cbp):
                ok = ridx < len(vals)
                cbp_tab[a, ok] = vals[ridx[ok]]
        frames = b"".join(chunks)
        if self.cfg.delivery == "cell":
            payload = build_delivery(self.name, now_ns, rows, senders, meta, frames, mask, cbp_t, cbp_tab)
            self.transport.publish(keys.rx_cell_key(cell), payload)
            self.stats.deliveries_published += 1
        else:
            for k, dev in enumerate(rows):
                if not cbp_t and not mask[k].any():
                    continue
                payload = build_delivery(self.name, now_ns, [dev], senders, meta, frames, mask[k : k + 1],
                                         cbp_t, None if cbp_tab is None else cbp_tab[:, k : k + 1])
                self.transport.publish(keys.rx_key(cell, dev), payload)
                self.stats.deliveries_published += 1
        self.stats.frames_delivered += int(mask.sum())

    # -- end ---------------------------------------------------------------------------------
    def finish(self, out_dir: Path) -> dict[str, Any]:
        chan_dir = out_dir / "channel"
        chan_dir.mkdir(parents=True, exist_ok=True)
        state = self.metrics.to_state()
        summary = {
            "name": self.name,
            "cells": sorted(self.cells) if self.cells is not None else None,
            "tx_received": self.stats.tx_received,
            "tx_late": self.stats.tx_late,
            "tx_malformed": self.stats.tx_malformed,
            "deliveries_published": self.stats.deliveries_published,
            "frames_delivered": self.stats.frames_delivered,
            "presence": self.stats.presence,
            "busy_s": round(self.stats.busy_s, 3),
            "loops": self.stats.loops,
            "loop_overruns": self.stats.loop_overruns,
        }
        tmp = chan_dir / f".{self.name}.json.tmp"
        tmp.write_text(json.dumps({"summary": summary, "metrics": state}))
        tmp.replace(chan_dir / f"{self.name}.json")
        return summary


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="v2p shaper", description=__doc__.splitlines()[0])
    p.add_argument("--router", action="append", required=True, metavar="ENDPOINT")
    p.add_argument("--scenario-json", required=True, help="resolved scenario written by 'v2p run'")
    p.add_argument("--run-id", required=True)
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--name", default="shaper0")
    p.add_argument("--cells", help="comma-separated geohash cells this shaper owns (default: all)")
    p.add_argument("--hold-ms", type=float, default=3.0,
                   help="how long a transmission window stays open for late arrivals (ms)")
    p.add_argument("--max-run-s", type=float, default=None,
                   help="stop by itself this long after tick 0 (default: scenario duration + 10 s)")
    return p.parse_args(list(argv))


def main(argv: Sequence[str]) -> int:
    from bridge.zenoh_transport import ZenohTransport
    from v2p_mesh.geohash import is_valid
    from v2p_mesh.scenario import load_resolved

    args = parse_args(argv)
    cells = None
    if args.cells:
        cells = {c.strip() for c in args.cells.split(",") if c.strip()}
        bad = [c for c in cells if not is_valid(c)]
        if bad:
            print(f"v2p shaper: error: --cells: {bad[0]!r} is not a geohash", file=sys.stderr)
            return 2
    scenario = load_resolved(Path(args.scenario_json))
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    max_run_s = args.max_run_s if args.max_run_s is not None else scenario.duration_s + 10.0
    with ZenohTransport(args.router, what=f"shaper {args.name}") as transport:
        shaper = Shaper(scenario, transport, args.name, args.run_id, cells, args.hold_ms)
        print(f"ready shaper {args.name} cells={args.cells or 'all'}", flush=True)
        q = shaper.quantum_ns
        next_ns = (time.time_ns() // q + 1) * q
        while not stop.is_set() and not shaper.stopped:
            now = time.time_ns()
            if now < next_ns:
                time.sleep((next_ns - now) / 1e9)
            elif now - next_ns > q:
                shaper.stats.loop_overruns += 1
                next_ns = now
            shaper.step(time.time_ns())
            next_ns += q
            if shaper.start_ns is not None and time.time_ns() > shaper.start_ns + int(max_run_s * 1e9):
                break
        summary = shaper.finish(Path(args.out))
        print(f"shaper {args.name} done: {json.dumps(summary)}", flush=True)
    return 0
