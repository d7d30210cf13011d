"""Typed, frozen configuration sections shared by the scenario file and the modules.

Each section has the paper's / FACTS.md defaults; a scenario file overrides any field.
Modules take these objects as plain values: nothing here reads files or the environment.
"""

from __future__ import annotations

import msgspec


class ChannelConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The air between devices (FACTS.md section 4)."""

    model: str = "three-log-distance"  # disc | log-distance | three-log-distance | two-ray
    fading: str = "nakagami"  # none | nakagami
    range_m: float = 500.0  # the 'disc' model's fixed range
    frequency_hz: float = 5.9e9
    # log-distance: PL(d) = ref_loss_db + 10 * exponent * log10(d / 1 m)
    ref_loss_db: float = 46.68
    exponent: float = 2.0
    # three-log-distance (ns-3): exponents per segment, segment edges in metres
    exponents: tuple[float, float, float] = (1.9, 3.8, 3.8)
    distances_m: tuple[float, float, float] = (1.0, 200.0, 500.0)
    # two-ray ground: antenna heights
    antenna_height_vehicle_m: float = 1.5
    antenna_height_phone_m: float = 1.2
    # nakagami-m: m below / above the split distance
    nakagami_m: tuple[float, float] = (1.5, 0.75)
    nakagami_split_m: float = 80.0
    tx_power_vehicle_dbm: float = 20.0
    tx_power_phone_dbm: float = 10.0
    sensitivity_dbm: float = -92.0
    cca_dbm: float = -85.0  # preamble-detection / CCA busy threshold
    noise_figure_db: float = 9.0
    bandwidth_hz: float = 10e6
    mcs: int = 2  # 0..7 -> 3, 4.5, 6, 9, 12, 18, 24, 27 Mb/s at 10 MHz
    aifsn: int = 7
    cw: int = 15
    security_overhead_bytes: int = 0
    wsmp_header_bytes: int = 7
    mpdu_bytes: int | None = None  # fixed MPDU size overriding the computed one
    base_latency_ms: float = 0.0
    jitter_ms: float = 0.0
    quantum_ms: float = 5.0  # shaper delivery batching quantum
    # how long the shaper keeps a window open for transmissions still on their way to it: a
    # saturated machine delays them, and a frame that misses its window is shifted later
    hold_ms: float = 3.0
    # "cell": one delivery per cell and quantum, a bit mask row per receiver (bounded message
    # rate at hundreds of receivers); "receiver": one delivery per receiver and quantum
    delivery: str = "cell"
    # "quantum": every receiver gets what it heard every quantum (latency as modelled, up to
    # one quantum late); "tick": each receiver gets one batch per 100 ms tick, published just
    # before its tick (what its application would have read by then): a fifth of the
    # messages at a 20 ms quantum, what hundreds of device processes on a few cores need
    schedule: str = "quantum"
    cell_precision: int = 6  # geohash characters of the cells in the keys


class SafetyConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Target classification and collision detection (paper IV.A, FACTS.md section 1)."""

    t_drd_s: float = 2.5  # driver reaction delay
    d_max_a: float = -5.308  # d_max = d_max_a + d_max_b * v_brk  (m/s^2)
    d_max_b: float = -0.086
    t_guard_s: float = 1.0
    t_mod_s: float = 2.0
    d_mod_mps2: float = -3.4  # AASHTO comfortable deceleration (paper gives none)
    lane_width_m: float = 3.6
    tick_s: float = 0.1
    record_expiry_s: float = 1.0
    prediction_horizon_s: float = 3.0
    hysteresis_ticks: int = 3  # ticks a warning level must stay clear before it drops
    stationary_speed_mps: float = 0.5


class CongestionConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Transmit policy of phones and vehicles (paper IV.B, FACTS.md section 3)."""

    phone_policy: str = "fixed"  # fixed | j2945 | etsi-dcc | paper
    vehicle_policy: str = "fixed"  # fixed | j2945
    fixed_interval_s: float = 0.1
    approach_range_m: float = 300.0  # 'paper': a vehicle closer than this, approaching, wakes the phone
    cluster_radius_m: float = 3.0
    min_vehicles_for_full_range: int = 3


class PowerConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Context awareness and the phone's energy model (paper IV.B)."""

    enabled: bool = False
    stationary_gyro_std_dps: float = 0.5
    stationary_dwell_s: float = 2.0
    indoor_dwell_s: float = 2.0
    in_vehicle_dwell_s: float = 2.0
    no_vehicle_range_m: float = 500.0
    no_vehicle_dwell_s: float = 3.0
