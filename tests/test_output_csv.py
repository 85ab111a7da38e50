"""run.csv: every writer writes each double so that it reads back bit for bit (checked
with Python's own float parser and every reader), under the header COLUMNS, in chunks of
rows; the compiled writer's text is byte for byte Python's "%.17g"."""

import dataclasses
import sys
import tracemalloc

import numpy as np
import pytest

from usbl_homing.io import output
from usbl_homing.io.output import (CSV_READERS, CSV_WRITERS, csv_reader, csv_writer, read_csv,
                                read_run, write_csv, write_npz)
from usbl_homing.engine.runner import simulate
from usbl_homing.scenario import load_scenario
from usbl_homing.engine.simulation import COLUMNS

N_COLUMNS = len(COLUMNS)


def installed(engine):
    try:
        return (csv_writer if engine in CSV_WRITERS else csv_reader)(engine) == engine
    except ValueError:
        return False


def params(engines):
    return [pytest.param(e, marks=pytest.mark.skipif(not installed(e), reason=f"{e} missing"))
            for e in engines]


def hard_log(rows=1500, seed=7):
    """Doubles of every kind: uniform random bit patterns (all exponents, subnormals, NaNs
    with payloads), magnitudes 1e-300..1e300, integers, ties of 17-digit rounding, powers of
    two and ten and their neighbours, the extremes, signed zeros and infinities."""
    rng = np.random.default_rng(seed)
    bits = rng.integers(0, 2**64, size=(rows, N_COLUMNS), dtype=np.uint64).view(np.float64)
    mags = np.sign(rng.standard_normal((rows, N_COLUMNS))) * 10.0 ** rng.uniform(
        -300, 300, (rows, N_COLUMNS))
    ints = rng.integers(-2**53, 2**53, size=(rows, N_COLUMNS)).astype(np.float64)
    special = np.array([0.0, -0.0, np.nan, np.inf, -np.inf, 5e-324, -5e-324,
                        2.2250738585072014e-308,
                        2.2250738585072009e-308, 1.7976931348623157e308, 1.0, -1.0, 0.1, 1e23,
                        9007199254740993.0, 1 + 2.0**-17, 0.3, 1e16, 1e17, 123456789012345678.0])
    ties = np.arange(1, 2**10, 2.0)[:, None] / 2.0 ** np.arange(2, 32)  # d 2^-(j+1), d odd
    edges = np.concatenate([special, ties.ravel(), 2.0 ** np.arange(-1074, 1024, 7.0),
                            np.nextafter(10.0 ** np.arange(-307, 308, 3.0), 0),
                            np.nextafter(10.0 ** np.arange(-307, 308, 3.0), np.inf)])
    edges = np.resize(edges, (rows // 3, N_COLUMNS))
    return np.concatenate([bits, mags, ints, edges])


def same_doubles(a, b):
    """Bit for bit, except that a NaN need only be read back as a NaN (text keeps no sign or
    payload of a NaN)."""
    a, b = np.asarray(a), np.asarray(b)
    nan = np.isnan(a)
    return (a.shape == b.shape and np.array_equal(nan, np.isnan(b))
            and np.array_equal(a[~nan].view(np.uint64), b[~nan].view(np.uint64)))


def as_rows(columns):
    return np.column_stack([columns[name] for name in COLUMNS])


@pytest.fixture(scope="module")
def log():
    return hard_log()


@pytest.mark.parametrize("engine", params(CSV_WRITERS))
def test_every_double_reads_back_bit_for_bit(engine, log, tmp_path):
    path = tmp_path / "run.csv"
    write_csv(path, log, engine=engine)
    lines = path.read_text().splitlines()
    assert lines[0] == ",".join(COLUMNS)
    assert len(lines) == 1 + log.shape[0]
    # Python's float() is an independent, correctly rounded parser
    parsed = np.array([[float(cell) for cell in line.split(",")] for line in lines[1:]])
    assert same_doubles(log, parsed)
    assert np.array_equal(np.signbit(log[log == 0]), np.signbit(parsed[log == 0]))  # -0.0 kept
    for reader in CSV_READERS:
        if installed(reader):
            columns = read_csv(path, engine=reader)
            assert list(columns) == list(COLUMNS)
            assert same_doubles(log, as_rows(columns)), (engine, reader)


def test_compiled_writer_is_byte_for_byte_percent_17g(log, tmp_path):
    write_csv(tmp_path / "numba.csv", log, engine="numba")
    row = ",".join(["%.17g"] * N_COLUMNS)  # Python's correctly rounded formatting
    expected = ",".join(COLUMNS) + "\n" + "".join(row % tuple(r) + "\n" for r in log.tolist())
    assert (tmp_path / "numba.csv").read_text() == expected
    # doubles with few fractional bits: decimal ties of the 17th digit, rounded to even
    rng = np.random.default_rng(5)
    ties = np.ldexp(rng.integers(2**52, 2**53, (400, N_COLUMNS)).astype(np.float64),
                    rng.integers(-60, 10, (400, N_COLUMNS)))
    write_csv(tmp_path / "ties.csv", ties, engine="numba")
    assert (tmp_path / "ties.csv").read_text().splitlines()[1:] == [
        row % tuple(r) for r in ties.tolist()]


@pytest.mark.parametrize("engine", params(CSV_READERS))
def test_reads_the_files_of_the_earlier_writer(engine, log, tmp_path):
    path = tmp_path / "run.csv"  # np.savetxt with %.17g, as run.csv was written before
    np.savetxt(path, log[:200], delimiter=",", fmt="%.17g", header=",".join(COLUMNS),
               comments="")
    assert same_doubles(log[:200], as_rows(read_csv(path, engine=engine)))


def test_auto_choice_and_the_fallback_without_polars_or_compiling(monkeypatch, log, tmp_path):
    compiled = "numpy" if output.numba.config.DISABLE_JIT else "numba"
    assert csv_writer(values=output.CSV_COMPILED_MIN_VALUES) == compiled
    assert csv_writer(values=output.CSV_COMPILED_MIN_VALUES - 1) == "numpy"  # no compiling
    if installed("polars"):
        assert csv_reader() == "polars"
    monkeypatch.setitem(sys.modules, "polars", None)  # makes `import polars` fail
    monkeypatch.setattr(output.numba.config, "DISABLE_JIT", True)
    assert csv_reader() == "numpy"
    assert csv_writer(values=10**9) == "numpy"
    with pytest.raises(ValueError, match=r"engine: polars is not installed.*fast-csv"):
        csv_writer("polars")
    monkeypatch.setattr(output, "CSV_COMPILED_MIN_VALUES", 1)
    write_csv(tmp_path / "run.csv", log)  # "auto": numpy alone, read by numpy alone
    assert same_doubles(log, as_rows(read_csv(tmp_path / "run.csv")))


def test_bad_arguments_name_the_argument(tmp_path):
    with pytest.raises(ValueError,
                       match=r"engine: must be 'auto' or one of numba, numpy, polars, got 'excel'"):
        write_csv(tmp_path / "run.csv", np.zeros((2, N_COLUMNS)), engine="excel")
    with pytest.raises(ValueError, match=r"engine: must be 'auto' or one of polars, numpy"):
        read_csv(tmp_path / "run.csv", engine="numba")
    with pytest.raises(ValueError, match=rf"traj: the log must be rows x {N_COLUMNS}"):
        write_csv(tmp_path / "run.csv", np.zeros((2, 3)))
    path = tmp_path / "holes.csv"
    path.write_text(",".join(COLUMNS) + "\n" + ",".join(["1"] * (N_COLUMNS - 1)) + ",\n")
    for engine in ("polars",):
        if installed(engine):
            with pytest.raises(ValueError, match=rf"empty cells in column {COLUMNS[-1]}"):
                read_csv(path, engine=engine)


@pytest.mark.parametrize("engine", params(CSV_WRITERS))
def test_writing_holds_one_chunk_not_the_log(engine, monkeypatch, tmp_path):
    monkeypatch.setattr(output, "CSV_CHUNK_VALUES", {e: 1 << 12 for e in CSV_WRITERS})
    data = np.random.default_rng(3).standard_normal((10_000, N_COLUMNS))  # 4.7 MB
    write_csv(tmp_path / "warm.csv", data[:10], engine=engine)  # imports outside the count
    tracemalloc.start()
    try:
        write_csv(tmp_path / "run.csv", data, engine=engine)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak <= 0.1 * data.nbytes
    assert same_doubles(data, as_rows(read_csv(tmp_path / "run.csv")))


def test_a_short_run_as_csv_and_npz_reads_back_equal(tmp_path):
    sc = dataclasses.replace(load_scenario("paper-1"), t_max=5.0)
    traj = simulate(sc, seed=0)
    write_csv(tmp_path / "run.csv", traj)
    write_npz(tmp_path / "run.npz", traj)
    from_csv, from_npz = read_run(tmp_path / "run.csv"), read_run(tmp_path / "run.npz")
    assert list(from_csv) == list(from_npz) == list(COLUMNS)
    assert from_csv["t"][-1] == pytest.approx(5.0)
    for name in COLUMNS:
        assert same_doubles(from_npz[name], from_csv[name]), name
    assert same_doubles(traj.data, as_rows(from_csv))


def test_the_compiled_writer_runs_uncompiled_for_debugging(tmp_path):
    """NUMBA_DISABLE_JIT=1: the same kernel as plain Python gives the same "%.17g" text, and
    "auto" writes with numpy."""
    import os
    import subprocess
    from pathlib import Path

    code = (
        "import sys; sys.path.insert(0, sys.argv[1]); import numpy as np\n"
        "from test_output_csv import hard_log, N_COLUMNS\n"
        "from usbl_homing.io.output import csv_writer, write_csv\n"
        "x = hard_log(60); write_csv(sys.argv[2], x, engine='numba')\n"
        "row = ','.join(['%.17g'] * N_COLUMNS)\n"
        "assert open(sys.argv[2]).read().splitlines()[1:] == [row % tuple(r) for r in x.tolist()]\n"
        "assert csv_writer(values=10**9) == 'numpy'\n")
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    env["PYTHONPATH"] = os.pathsep.join(
        [str(Path(output.__file__).parents[1])] + env.get("PYTHONPATH", "").split(os.pathsep))
    subprocess.run([sys.executable, "-c", code, str(Path(__file__).parent),
                    str(tmp_path / "run.csv")], env=env, check=True, timeout=120)
