"""Splitting the scenario's geohash cells between several shapers.

Each shaper owns a set of cells (it delivers to the receivers in them) and listens to
every cell within radio range of them. The split is by cells the scenario's devices
visit, sampled once a second along their motion, dealt out in geohash order so each
shaper gets a compact region.
"""

from __future__ import annotations

from typing import Any

from v2p_mesh import geohash
from v2p_mesh.errors import ConfigError


def visited_cells(scenario: Any, precision: int | None = None, step_s: float = 1.0) -> list[str]:
    """The cells (of the scenario's ``channel.cell_precision`` unless given) its devices visit."""
    from v2p_mesh.geodesy import LocalFrame

    if precision is None:
        precision = scenario.channel.cell_precision
    from v2p_mesh.mobility import state_at

    o = scenario.origin
    frame = LocalFrame(o.lat_deg, o.lon_deg, o.elev_m)
    cells: set[str] = set()
    n = int(scenario.duration_s / step_s) + 1
    for spec in scenario.devices:
        for k in range(n + 1):
            kin = state_at(spec, scenario, min(k * step_s, scenario.duration_s))
            lat, lon, _h = frame.to_geodetic(kin.e_m, kin.n_m, 0.0)
            cells.add(geohash.encode(float(lat), float(lon), precision))
    return sorted(cells)


def split_cells(scenario: Any, n_shapers: int, precision: int | None = None) -> list[list[str] | None]:
    """One cell list per shaper; ``[None]`` (= every cell) for a single shaper. Cells are of
    the scenario's ``channel.cell_precision`` unless ``precision`` is given: the keys the
    devices publish on have that many characters."""
    if precision is None:
        precision = scenario.channel.cell_precision
    if n_shapers < 1:
        raise ConfigError(f"need at least one shaper, got {n_shapers}")
    if n_shapers == 1:
        return [None]
    cells = visited_cells(scenario, precision)
    if len(cells) < n_shapers:
        raise ConfigError(f"the scenario visits only {len(cells)} geohash cells of precision {precision}: "
                          f"too few for {n_shapers} shapers (use fewer shapers or a finer cell_precision)")
    out: list[list[str] | None] = []
    per = len(cells) / n_shapers
    for i in range(n_shapers):
        out.append(cells[round(i * per): round((i + 1) * per)])
    return out
