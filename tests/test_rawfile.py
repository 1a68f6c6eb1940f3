"""Raw file format v2 (compressed, quantised encoder counts) and reading old v1 files."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from server.storage.rawfile import (
    CHUNK_HEADER_SIZE,
    FORMAT_VERSION,
    QUANTA,
    RawColumn,
    RawReader,
    RawWriter,
    sample_column,
)

Q = QUANTA["position_m"]
COLS = [sample_column("t_s"), sample_column("position_m"), sample_column("voltage_v")]


def encoder_chunk(first: int, n: int) -> dict[str, np.ndarray]:
    """Samples as the rigs give them: t = k T, the position on the 0.5 um encoder grid."""
    k = np.arange(first, first + n)
    x = 2.5e-4 * np.sin(2 * np.pi * 50 * k * 1e-4)
    return {
        "t_s": k * 1e-4,
        "position_m": np.floor(x / Q + 0.5) * Q,
        "voltage_v": 20 * np.cos(2 * np.pi * 50 * k * 1e-4),
    }


def read_all(path: Path) -> dict[str, np.ndarray]:
    with RawReader(path) as r:
        parts = [cols for _, cols in r.iter_chunks()]
        names = [c.name for c in r.columns]
    return {n: np.concatenate([p[n] for p in parts]) for n in names}


def test_v2_round_trip_is_exact_and_compact(tmp_path: Path) -> None:
    path = tmp_path / "r.hfrr"
    w = RawWriter(path, COLS, {"sample_rate_hz": 10_000.0})
    for first in range(0, 60_000, 20_000):
        w.append(first, encoder_chunk(first, 20_000))
    w.close()
    with RawReader(path) as r:
        assert r.version == FORMAT_VERSION == 2
        assert r.columns[1] == RawColumn("position_m", "<i4", "m", Q)
        assert [c.first_index for c in r.chunks()] == [0, 20_000, 40_000]
    data = read_all(path)
    ref = encoder_chunk(0, 60_000)
    assert data["t_s"].dtype == np.float64 and np.array_equal(data["t_s"], ref["t_s"])
    # the encoder counts come back as the very same float64 positions
    assert data["position_m"].dtype == np.float64
    assert np.array_equal(data["position_m"], ref["position_m"])
    assert np.array_equal(data["voltage_v"], ref["voltage_v"].astype("<f4"))
    assert path.stat().st_size < 60_000 * 12


def test_off_grid_and_nan_positions_are_kept(tmp_path: Path) -> None:
    """A chunk whose positions are not on the encoder grid is stored as float64, not rounded;
    NaN (a column a block lacked) survives the integer encoding."""
    path = tmp_path / "r.hfrr"
    w = RawWriter(path, COLS)
    on = encoder_chunk(0, 1000)
    on["position_m"][[3, 500]] = np.nan
    off = encoder_chunk(1000, 1000)
    off["position_m"] = off["position_m"] + 1e-9
    w.append(0, on)
    w.append(1000, off)
    w.close()
    data = read_all(path)
    assert np.array_equal(data["position_m"][:1000], on["position_m"], equal_nan=True)
    assert np.isnan(data["position_m"][[3, 500]]).all()
    assert np.array_equal(data["position_m"][1000:], off["position_m"])


def test_v1_files_stay_readable(tmp_path: Path) -> None:
    path = tmp_path / "old.hfrr"
    cols = [RawColumn("t_s", "<f8", "s"), RawColumn("position_m", "<f4", "m")]
    w = RawWriter(path, cols, {"run_id": "old"}, version=1)
    ref = encoder_chunk(0, 3000)
    w.append(0, ref)
    w.append(3000, encoder_chunk(3000, 500))
    w.close()
    assert path.stat().st_size > 3500 * 12  # uncompressed: 8 + 4 B per sample
    with RawReader(path) as r:
        assert r.version == 1 and r.meta["run_id"] == "old"
        assert [c.n_rows for c in r.chunks()] == [3000, 500] and r.count() == 3500
    data = read_all(path)
    assert np.array_equal(data["t_s"][:3000], ref["t_s"])
    assert np.array_equal(data["position_m"][:3000], ref["position_m"].astype("<f4"))
    with pytest.raises(ValueError, match="quantised"):
        RawWriter(tmp_path / "bad.hfrr", COLS, version=1)


def test_torn_compressed_chunk_is_ignored(tmp_path: Path) -> None:
    path = tmp_path / "r.hfrr"
    w = RawWriter(path, COLS)
    for first in (0, 2000, 4000):
        w.append(first, encoder_chunk(first, 2000))
    w.close()
    with RawReader(path) as r:
        last = r.chunks()[2]
    os.truncate(path, last.offset + CHUNK_HEADER_SIZE + last.payload_size // 2)
    with RawReader(path) as r:
        assert r.count() == 4000 and r.torn_reason == "payload beyond the end of the file"
    assert read_all(path)["t_s"].size == 4000


def test_time_is_stored_as_sample_counts_only_where_that_is_exact(tmp_path: Path) -> None:
    """t = k T is stored as the counts k (4 B a sample instead of 8) and read back bit for
    bit; a chunk with any time off that grid, by however little, is kept as float64."""
    path = tmp_path / "r.hfrr"
    w = RawWriter(path, COLS)
    on = encoder_chunk(0, 20_000)
    jitter = encoder_chunk(20_000, 20_000)
    jitter["t_s"][7] = np.nextafter(jitter["t_s"][7], 1.0)  # one ulp off the grid
    w.append(0, on)
    size_on = w.size
    w.append(20_000, jitter)
    w.close()
    with RawReader(path) as r:
        assert r.columns[0] == RawColumn("t_s", "<i4", "s", 1e-4)
    data = read_all(path)
    assert np.array_equal(data["t_s"][:20_000], on["t_s"])
    assert np.array_equal(data["t_s"][20_000:], jitter["t_s"])
    assert path.stat().st_size - size_on > size_on  # the float64 times cost more


def test_units_come_from_the_names_and_the_exports_keep_their_units_and_decimals() -> None:
    from server.devices.rig import SLOW_COLUMNS
    from server.model.cycles import CYCLE_FIELDS
    from server.storage.cyclefile import cycle_columns
    from server.storage.export import CYCLE_COLUMNS, SLOW_EXPORT_COLUMNS
    from server.storage.rawfile import unit_of
    from server.storage.runfile import slow_columns

    names = ["t_s", "position_m", "amplitude_um", "voltage_v", "friction_n", "film_pct"]
    assert [unit_of(n) for n in names] == ["s", "m", "µm", "V", "N", "%"]
    assert unit_of("fluid_temperature_c") == "°C" and unit_of("index") == ""
    assert unit_of("thd") == unit_of("heater_duty") == unit_of("friction_coefficient") == "1"
    # the cycles and slow CSV / JSON / Parquet columns as the formats have always had them
    assert [c[0] for c in CYCLE_COLUMNS] == ["index", *CYCLE_FIELDS]
    assert [c[1] for c in CYCLE_COLUMNS] == [0, 6, 4, 4, 4, 6, 5, 6, 5, 4, 2, 3]
    units = ["", "s", "µm", "µm", "µm", "1", "N", "1", "N", "V", "%", "°C"]
    assert [c[2] for c in CYCLE_COLUMNS] == units
    assert {n: (d, u) for n, d, u, _ in SLOW_EXPORT_COLUMNS} == {
        "t_s": (3, "s"),
        "fluid_temperature_c": (3, "°C"),
        "heater_duty": (4, "1"),
        "ambient_temperature_c": (3, "°C"),
        "ambient_rh_pct": (3, "%"),
    }
    assert [c.name for c in slow_columns()] == list(SLOW_COLUMNS)
    assert [c.unit for c in slow_columns()] == ["s", "°C", "1", "°C", "%"]
    assert {c.name: c.unit for c in cycle_columns()}["amplitude_um"] == "µm"
