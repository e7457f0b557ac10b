"""The cells of a replay table: its columns, its two storages, and reading a cells file.

Storage (the manifest's ``dtype``): ``float32`` keeps every column exact (memory-mapped
read-only, shared by vector-env workers without copies); ``packed`` (the shipped tables) keeps
float32 only where an observation or a reward reads (:data:`EXACT_COLUMNS`: abs_rel, the
entropy statistics, abs_rel at every lag), float16 where only reports read an unbounded metric
(:data:`HALF_COLUMNS`) and 8-bit codes of 1/254 for the fractions that only reports read
(:data:`FRACTION_COLUMNS`: a1, a2, a3, a1 at every lag; absolute error ≤ 1/508): 65 bytes a row
instead of 104. Both load as the same float32 [n_rows, N_COLS] array.

A cells file is read only after its kind (a regular file), its ``.npy`` header (the manifest's
storage and the key's row count) and its size are checked, then its checksum: a file of any other
dtype, shape or length is refused before it is hashed or mapped, whatever its manifest says.
"""

from __future__ import annotations

import stat
from pathlib import Path
from typing import Any

import numpy as np

from ut3_gym._internal.files import read_json, sha256_file
from ut3_gym._internal.paths import path_kind
from ut3_gym._internal.schema import BOUNDS, check_ks, whole
from ut3_gym.metrics import ABS_REL_MAX, METRIC_NAMES, STREAM_METRIC_NAMES
from ut3_gym.model.inference import STAT_NAMES
from ut3_gym.ttt.clock import LAG_MAX

N_BASE = 10
"""Per cell: 7 depth metrics, then entropy mean, std, p90 [nats] (what the λ protocol reads)."""
N_COLS = N_BASE + LAG_MAX * len(STREAM_METRIC_NAMES)
"""Then abs_rel at lags 1 … LAG_MAX, then a1 at lags 1 … LAG_MAX."""
TABLE_FORMAT = 2
"""1: the λ protocol's 10 columns; 2: plus the streaming lags."""
COLUMN_NAMES: tuple[str, ...] = (
    *METRIC_NAMES,
    *STAT_NAMES,
    *(f"{m}@{lag}" for m in STREAM_METRIC_NAMES for lag in range(1, LAG_MAX + 1)),
)
"""The N_COLS columns; ``abs_rel@3`` is abs_rel against the ground truth 3 frames later."""
EXACT_COLUMNS = tuple(
    i for i, c in enumerate(COLUMN_NAMES) if c.split("@")[0] in ("abs_rel", *STAT_NAMES)
)
"""Columns the observation or a reward of either protocol reads: float32 in every storage."""
FRACTION_COLUMNS = tuple(
    i for i, c in enumerate(COLUMN_NAMES) if c.split("@")[0] in ("a1", "a2", "a3")
)
"""Fractions in [0, 1] that only reports read: 8-bit codes in packed storage."""
HALF_COLUMNS = tuple(
    i for i in range(len(COLUMN_NAMES)) if i not in EXACT_COLUMNS + FRACTION_COLUMNS
)
"""The other report-only metrics (sq_rel, rmse, rmse_log): float16 in packed storage."""
FRACTION_SCALE = 254
"""Packed fractions are round(254·v); the code 255 is NaN (lags past the stream's end)."""
PACKED_DTYPE = np.dtype([("exact", "<f4", (len(EXACT_COLUMNS),)),
                         ("half", "<f2", (len(HALF_COLUMNS),)),
                         ("frac", "u1", (len(FRACTION_COLUMNS),))])  # fmt: skip
PRECISIONS = ("float32", "packed")
"""Storages of a table (``ut3-gym tabulate --precision``)."""


def pack(cells: np.ndarray) -> np.ndarray:
    """float32 cells [n, N_COLS] → packed records [n] (:data:`PACKED_DTYPE`); a ``ValueError``
    for cells the storage cannot hold as they are: fractions outside [0, 1], half-precision
    columns beyond float16's range (they had been clipped or become inf)."""
    if not (isinstance(cells, np.ndarray) and cells.ndim == 2 and cells.shape[1] == N_COLS
            and cells.dtype == np.float32):  # fmt: skip
        raise ValueError(
            f"pack: cells are {type(cells).__name__} {getattr(cells, 'shape', '')} of "
            f"{getattr(cells, 'dtype', '')}; valid: float32 [n, {N_COLS}]"
        )
    frac, half = cells[:, FRACTION_COLUMNS], cells[:, HALF_COLUMNS]
    if ((frac < 0) | (frac > 1)).any() or (np.abs(half) > np.finfo(np.float16).max).any():
        raise ValueError("pack: fractions outside [0, 1] or values beyond float16 (65504)")
    out = np.empty(len(cells), PACKED_DTYPE)
    out["exact"] = cells[:, EXACT_COLUMNS]
    out["half"] = cells[:, HALF_COLUMNS]
    frac = cells[:, FRACTION_COLUMNS]
    codes = np.rint(np.clip(np.nan_to_num(frac, nan=0.0), 0.0, 1.0) * FRACTION_SCALE)
    out["frac"] = np.where(np.isnan(frac), 255, codes).astype(np.uint8)
    return out


def unpack(records: np.ndarray) -> np.ndarray:
    """Packed records [n] → float32 cells [n, N_COLS] (inverse of :func:`pack` up to the
    storage's rounding)."""
    if not (isinstance(records, np.ndarray) and records.dtype == PACKED_DTYPE):
        raise ValueError(f"unpack: records of dtype {getattr(records, 'dtype', type(records))}; "
                         "valid: pack(...)'s records")  # fmt: skip
    cells = np.empty((len(records), N_COLS), np.float32)
    cells[:, EXACT_COLUMNS] = records["exact"]
    cells[:, HALF_COLUMNS] = records["half"]
    codes = records["frac"]
    frac = codes.astype(np.float32) / FRACTION_SCALE
    cells[:, FRACTION_COLUMNS] = np.where(codes == 255, np.nan, frac)
    return cells


def check_key(key: Any) -> None:
    """Refuse a table key (:class:`~ut3_gym.replay.tables.TableKey`) whose ks are not 1 … 16
    increasing step counts in ``BOUNDS["k"]`` (a key of ks (1, 1, 4, 8, 16) had mapped two
    actions to one row), or whose seed or length is out of ``BOUNDS``: a ``ValueError``."""
    if not isinstance(key.ks, tuple):  # a key's ks are hashed: a tuple, never a list
        raise ValueError(f"TableKey: ks = {key.ks!r}; valid: a tuple of increasing step counts")
    check_ks(key.ks, "TableKey")
    for name, value, b in (("seed", key.seed, "seed"), ("length", key.length, "length")):
        if type(value) is not int or not BOUNDS[b].lo <= value <= BOUNDS[b].hi:
            raise ValueError(
                f"TableKey: {name} = {value!r}; valid: {int(BOUNDS[b].lo)} … {int(BOUNDS[b].hi)}"
            )


def n_rows(T: int, n_k: int) -> int:
    """Rows of a table of T frames and n_k ks: the source's T, then n_k·T(T+1)/2."""
    if not (whole(T) and whole(n_k) and T >= 1 and n_k >= 0):
        raise ValueError(f"n_rows: T = {T!r}, n_k = {n_k!r}; valid: integers T ≥ 1, n_k ≥ 0")
    T, n_k = int(T), int(n_k)  # Python integers: numpy's int64 had overflowed at T = 2³¹
    return T + n_k * T * (T + 1) // 2


def frames_of_rows(T: int, n_k: int) -> np.ndarray:
    """[n_rows] int: the frame t of every row (the source's rows, then per state (j, k) the
    frames j … T − 1, in the order of :func:`~ut3_gym.replay.tables.row_of`)."""
    blocks = [np.arange(T)] + [np.arange(j, T) for j in range(T) for _ in range(n_k)]
    return np.concatenate(blocks)


def stored_layout(storage: str, rows: int) -> tuple[np.dtype, tuple[int, ...]]:
    """(dtype, shape) of a ``storage`` (:data:`PRECISIONS`) file of ``rows`` rows."""
    if storage == "packed":
        return PACKED_DTYPE, (rows,)
    return np.dtype("<f4"), (rows, N_COLS)


HEADER_MAX_BYTES = 10_000
"""[bytes] Longest ``.npy`` header read (numpy's own limit; a table's is 128)."""


def _header(f: Any, size: int) -> tuple[tuple[int, ...], bool, np.dtype]:
    """(shape, Fortran order, dtype) of the ``.npy`` file ``f`` of ``size`` bytes; its header
    length is checked against :data:`HEADER_MAX_BYTES` and the file before it is read."""
    start = f.read(10)
    if len(start) < 10 or start[:6] != b"\x93NUMPY":
        raise ValueError("no .npy magic")
    version = (start[6], start[7])
    if version == (1, 0):
        length, offset = int.from_bytes(start[8:10], "little"), 10
    elif version == (2, 0):
        length, offset = int.from_bytes(start[8:10] + f.read(2), "little"), 12
    else:
        raise ValueError(f"npy format version {version[0]}.{version[1]}")
    if length > HEADER_MAX_BYTES or offset + length > size:
        raise ValueError(f"a header of {length} bytes (at most {HEADER_MAX_BYTES})")
    f.seek(0)
    np.lib.format.read_magic(f)
    read = np.lib.format.read_array_header_1_0
    if version == (2, 0):
        read = np.lib.format.read_array_header_2_0
    shape, fortran, dtype = read(f, max_header_size=HEADER_MAX_BYTES)
    return tuple(shape), bool(fortran), dtype


def read_cells(path: Path, storage: str, T: int, n_k: int, sha256: str) -> np.ndarray:
    """The float32 cells [n_rows(T, n_k), N_COLS] of the table file ``path`` (read-only;
    memory-mapped in ``float32`` storage), after its kind, header, size, checksum and values
    are checked (:func:`check_cells`).

    Raises:
        ValueError: saying what the file is (missing, not a regular file, no ``.npy`` numpy
            writes, another dtype or shape than ``storage`` holds, truncated, corrupted, or
            holding values no tabulation writes), on one line, without the file's name.
    """
    rows = n_rows(T, n_k)
    try:
        st = path.stat()
    except (OSError, RuntimeError):  # missing, a dangling link or a loop
        raise ValueError(f"is {path_kind(path)} (its manifest is there)") from None
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(f"is {path_kind(path)}, not a table file")
    dtype, shape = stored_layout(storage, rows)
    try:
        with path.open("rb") as f:
            got_shape, fortran, got_dtype = _header(f, st.st_size)
            offset = f.tell()
    except (OSError, ValueError, EOFError, TypeError, SyntaxError, MemoryError) as err:
        first = (str(err).strip().splitlines() or [type(err).__name__])[0]
        raise ValueError(f"is no .npy array numpy writes ({first})") from None
    if got_dtype != dtype or got_shape != shape or fortran:
        raise ValueError(
            f"holds {got_dtype} cells of shape {got_shape}"
            f"{' (Fortran order)' if fortran else ''}; its manifest's {storage} storage of "
            f"{rows} rows is {'packed records' if storage == 'packed' else dtype} of shape "
            f"{shape}"
        )
    size = offset + int(np.prod(shape)) * dtype.itemsize
    if st.st_size != size:
        raise ValueError(
            f"is truncated or corrupted ({st.st_size} bytes, where its header and manifest "
            f"make {size})"
        )
    digest = sha256_file(path)
    if digest != sha256:
        raise ValueError(
            f"is truncated or corrupted (sha256 {digest[:12]}… ≠ manifest's {sha256[:12]}…)"
        )
    data = np.load(path, mmap_mode="r", allow_pickle=False)
    if storage == "packed":
        data = unpack(data)
        data.flags.writeable = False
    check_cells(data, T, n_k)
    return data


def check_cells(data: np.ndarray, T: int, n_k: int) -> None:
    """Refuse cells [n_rows(T, n_k), N_COLS] no tabulation writes, whatever the manifest says
    (a crafted file with a matching sha256): entropy statistics finite; metrics finite and ≥ 0,
    fractions (:data:`FRACTION_COLUMNS`) ≤ 1, abs_rel ≤ :data:`~ut3_gym.metrics.ABS_REL_MAX`,
    entropy_std ≥ 0, a1 ≤ a2 ≤ a3;
    and NaN exactly where there is nothing to score: every metric of a frame without ground
    truth (the source's abs_rel of that frame is NaN), and a lag's metrics where frame t + lag
    has none or lies past the stream's end.

    Raises:
        ValueError: saying what is wrong.
    """
    if not (whole(T) and whole(n_k) and T >= 2 and n_k >= 1):
        raise ValueError(f"check_cells: T = {T!r}, n_k = {n_k!r}; valid: integers T ≥ 2, n_k ≥ 1")
    shape = (n_rows(int(T), int(n_k)), N_COLS)
    if not (isinstance(data, np.ndarray) and data.dtype.kind == "f" and data.shape == shape):
        raise ValueError(
            f"check_cells: cells are {type(data).__name__} {getattr(data, 'shape', '')} of "
            f"{getattr(data, 'dtype', '')}; valid: a float array of shape {shape}"
        )
    stats = data[:, len(METRIC_NAMES) : N_BASE]
    a = data[:, [METRIC_NAMES.index(m) for m in ("a1", "a2", "a3")]]
    metrics = np.delete(data, np.s_[len(METRIC_NAMES) : N_BASE], axis=1)
    bad = ""
    if not np.isfinite(stats).all():
        bad = "non-finite entropy statistics"
    elif np.isinf(metrics).any():
        bad = "infinite metrics"
    elif (metrics < 0).any():
        bad = "negative metrics"
    elif (data[:, FRACTION_COLUMNS] > 1).any():
        bad = "fractions (a1, a2, a3) above 1"
    elif (data[:, [0, *range(N_BASE, N_BASE + LAG_MAX)]] > ABS_REL_MAX).any():  # each abs_rel
        bad = f"abs_rel above {ABS_REL_MAX:g} (max_depth / min_depth)"
    elif (stats[:, STAT_NAMES.index("entropy_std")] < 0).any():
        bad = "a negative entropy_std"
    elif ((a[:, 0] > a[:, 1]) | (a[:, 1] > a[:, 2])).any():  # NaN rows compare False
        bad = "a1 > a2 or a2 > a3 (the fractions of nested thresholds)"
    else:
        t = frames_of_rows(T, n_k)
        no_truth = np.append(np.isnan(data[:T, 0]), True)  # index T: past the stream's end
        expect = no_truth[t]
        if (np.isnan(data[:, : len(METRIC_NAMES)]) != expect[:, None]).any():
            bad = "NaN metrics of frames with ground truth, or numbers of frames without"
        for lag in range(1, LAG_MAX + 1):
            cols = [N_BASE + i * LAG_MAX + lag - 1 for i in range(len(STREAM_METRIC_NAMES))]
            target = no_truth[np.minimum(t + lag, T)]
            if not bad and (np.isnan(data[:, cols]) != target[:, None]).any():
                bad = (
                    f"NaN lag-{lag} metrics where frame t + {lag} has ground truth, or numbers "
                    "where it has none"
                )
    if bad:
        raise ValueError(f"holds {bad}, which no tabulation writes")


def check_replaceable(path: Path) -> None:
    """Refuse to write a table at ``path`` over files no tabulation wrote: its manifest, where
    one exists, must be a table manifest (a JSON object with ``key`` and ``sha256``; a stale or
    corrupt table of ours is rebuilt), and a cells file without a manifest must be a ``.npy``
    array (an interrupted write).

    Raises:
        FileExistsError: naming the files and what to do.
    """
    mpath = path.with_suffix(".json")
    ours = True
    if mpath.exists():
        try:
            m = read_json(mpath)
            ours = isinstance(m, dict) and isinstance(m.get("key"), dict) and "sha256" in m
        except (OSError, ValueError):
            ours = False
    elif path.exists() or path.is_symlink():
        ours = _is_npy(path)
    if not ours:
        raise FileExistsError(
            f"{path.parent}: {path.name} / {mpath.name} hold files no tabulation wrote; "
            "a table would replace them: move them away or give another --out"
        )


def _is_npy(path: Path) -> bool:
    """Whether ``path`` is a regular file starting with numpy's magic (checked first: opening a
    FIFO would block)."""
    if not path.is_file():
        return False
    try:
        with path.open("rb") as f:
            return f.read(6) == b"\x93NUMPY"
    except OSError:
        return False
