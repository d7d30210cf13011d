"""``v2p bench mesh``: the congestion study on real processes next to raw Zenoh pub/sub.

Runs (1) the ``congestion-study`` scenario (404 device processes, router, shaper) and
(2) a raw baseline: N processes, each a Zenoh client putting a 60-byte sample at 10 Hz
through one router to one subscriber, for the same duration, in the same invocation, and
prints tick miss ratio, messages/s through the router, latency p50/p99, PSS per device,
router and shaper CPU, and start-up time. Numbers, never assertions: the machine's load
matters, so both are measured in one run.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import struct
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np


def _raw_publisher(endpoint: str, index: int, start_ns: int, duration_s: float) -> None:
    from bridge.zenoh_transport import ZenohTransport

    with ZenohTransport([endpoint], what=f"raw publisher {index}") as t:
        k = 0
        payload_pad = b"\x00" * 52
        missed = 0
        while True:
            target = start_ns + int(k * 0.1e9) + index * 250_000 % 100_000_000
            now = time.time_ns()
            if now < target:
                time.sleep((target - now) / 1e9)
            elif now - target > 100_000_000:
                missed += 1
            if (time.time_ns() - start_ns) / 1e9 > duration_s:
                break
            t.publish(f"bench/raw/{index}", struct.pack("<q", time.time_ns()) + payload_pad)
            k += 1


def raw_baseline(n: int, duration_s: float, out: Path) -> dict[str, Any]:
    from bridge.zenoh_transport import ZenohTransport, use_small_runtime
    from deploy.services import start_router

    use_small_runtime()
    router, ep = start_router(out / "logs", name="raw-router")
    try:
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(["zenoh", "numpy"])
        with ZenohTransport([ep], what="raw subscriber") as sub_t:
            sub = sub_t.subscribe("bench/raw/**", capacity=1_000_000, timestamped=True)
            start_ns = time.time_ns() + 8_000_000_000
            t0 = time.monotonic()
            procs = [ctx.Process(target=_raw_publisher, args=(ep, i, start_ns, duration_s)) for i in range(n)]
            for p in procs:
                p.start()
            up_s = time.monotonic() - t0
            lat: list[int] = []
            count = 0
            end = start_ns + int(duration_s * 1e9) + 500_000_000
            while time.time_ns() < end:
                for s in sub.drain():
                    count += 1
                    lat.append(s.recv_ns - struct.unpack_from("<q", s.payload)[0])
                time.sleep(0.01)
            for p in procs:
                p.join(10)
                if p.is_alive():
                    p.kill()
        arr = np.array(lat, dtype=np.float64) / 1e6 if lat else np.array([np.nan])
        return {"processes": n, "duration_s": duration_s, "spawn_s": round(up_s, 2),
                "msgs_per_s": round(count / duration_s, 1), "expected_per_s": n * 10,
                "latency_ms_p50": round(float(np.percentile(arr, 50)), 3),
                "latency_ms_p99": round(float(np.percentile(arr, 99)), 3)}
    finally:
        router.stop()


def main(argv: Sequence[str]) -> int:
    p = argparse.ArgumentParser(prog="v2p bench mesh", description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=20.0, metavar="S")
    p.add_argument("--scenario", default="congestion-study")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="PATH=VALUE")
    p.add_argument("--out", default=None, metavar="DIR")
    p.add_argument("--skip-raw", action="store_true")
    p.add_argument("--time-dilation", metavar="D|auto", default=None,
                   help="run the study D times slower than the wall (see v2p run); rates are per wall second")
    a = p.parse_args(list(argv))
    from deploy.spawner import parse_args, run_scenario
    from v2p_mesh.scenario import load_scenario

    out = Path(a.out or f"runs/bench-mesh-{time.strftime('%Y%m%d-%H%M%S')}")
    out.mkdir(parents=True, exist_ok=True)
    n = len(load_scenario(a.scenario, a.overrides).devices)
    run_argv = [a.scenario, "--duration", str(a.duration), "--out", str(out / "run"), "--no-plots", "--quiet"]
    for o in a.overrides:
        run_argv += ["--set", o]
    if a.time_dilation is not None:
        run_argv += ["--time-dilation", a.time_dilation]
    # the study first: a process has one forkserver, and it must be the one that preloads
    # the device code (started by the raw baseline, every device would import it itself)
    report = run_scenario(parse_args(run_argv))
    raw = None if a.skip_raw else raw_baseline(n, a.duration, out / "raw")
    shapers = report.get("shapers") or [{}]
    dilation = report.get("time_dilation") or 1.0
    dur = report["duration_s"] * dilation  # wall seconds
    result = {
        "devices": report["devices"],
        "time_dilation": dilation,
        "startup_s": report["startup_s"],
        "tick_miss_ratio": report["tick_miss_ratio"],
        "tx_per_s": round(report["messages_sent"] / dur, 1),
        "deliveries_per_s": round(sum(s.get("deliveries_published", 0) for s in shapers) / dur, 1),
        "frames_received_per_s": round(report["messages_received"] / dur, 1),
        "latency_ms_p50": report["latency_ms"]["p50"],
        "latency_ms_p99": report["latency_ms"]["p99"],
        "pss_mb_per_device": report["pss_mb_per_device"],
        "cpu_share": report.get("services_cpu_share"),
        "device_cpu_ms_per_s": report.get("cpu_ms_per_s_per_device"),
        "device_tick_cpu_ms": report.get("tick_cpu_ms_per_device"),
        "shaper_tx_late": sum(s.get("tx_late", 0) for s in shapers),
        "shaper_loop_overruns": sum(s.get("loop_overruns", 0) for s in shapers),
        "raw": raw,
    }
    (out / "bench.json").write_text(json.dumps(result, indent=2))
    print(f"congestion study: {result['devices']} device processes up in {result['startup_s']} s")
    if dilation != 1.0:
        print(f"  time dilation       x{dilation:g} (10 Hz emulated = {10 / dilation:.3g} Hz on the wall; "
              "rates below per wall second, latency in emulated ms)")
    print(f"  tick miss ratio     {100 * (result['tick_miss_ratio'] or 0):.2f} %")
    print(f"  through the router  {result['tx_per_s']:.0f} tx/s in, {result['deliveries_per_s']:.0f} deliveries/s out "
          f"({result['frames_received_per_s']:.0f} frames/s received)")
    print(f"  latency p50 / p99   {result['latency_ms_p50']} / {result['latency_ms_p99']} ms")
    print(f"  PSS per device      {result['pss_mb_per_device']} MB (median)")
    print(f"  CPU (share of one core) {result['cpu_share']}")
    print(f"  CPU per device      {result['device_cpu_ms_per_s']} ms/s (median, all threads)")
    print(f"  CPU per tick        {result['device_tick_cpu_ms']} ms (median, main thread)")
    print(f"  shaper behind       {result['shaper_tx_late']} late transmissions, "
          f"{result['shaper_loop_overruns']} loop overruns")
    if raw:
        print(f"raw zenoh pub/sub: {raw['processes']} processes, {raw['msgs_per_s']:.0f} msg/s "
              f"(of {raw['expected_per_s']}), latency p50 / p99 {raw['latency_ms_p50']} / {raw['latency_ms_p99']} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
