"""frictiond in Python: the friction daemon's core on trace files and recordings.

The same core as the ``frictiond`` command line, built from the same crate. Results come back
as ``pyarrow.Table`` objects without a copy per row; polars (``polars.from_arrow``) and pandas
(``table.to_pandas()``) read them directly. A cycle's table row holds the fields of its JSON
Lines result, nested ones (``stats``, ``cylinders``) as Arrow structs and lists;
``table.flatten()`` spreads the structs into ``stats.fmep_mean_bar``-style columns.

A config is a TOML file path or a ``dict`` of the same sections; ``overrides`` is a ``dict`` of
dotted keys (``{"tdc.offset_deg": 0.4}``), as ``--set`` on the command line. The GIL is
released while the core runs, so threads run recordings side by side.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from typing import Any, Iterable, Mapping, Optional, Sequence, Union

import numpy as np
import pyarrow as pa

from . import _native

__all__ = [
    "analyze",
    "replay",
    "traces",
    "points",
    "validate",
    "export_dataset",
    "Traces",
    "Error",
    "ConfigError",
    "InputError",
    "ReadError",
    "DatasetExistsError",
    "__version__",
]

__version__ = _native.VERSION

PathLike = Union[str, "os.PathLike[str]"]
Config = Union[PathLike, Mapping[str, Any], None]


class Error(Exception):
    """Every failure of frictiond. ``details`` holds what the failure names (file, line, key)."""

    def __init__(self, message: str, details: Optional[dict] = None):
        super().__init__(message)
        self.message = message
        self.details = details or {}
        #: The file the failure names, if any.
        self.path: Optional[str] = self.details.get("path")
        #: The results read before a damaged part of the input, where there were any.
        self.partial: Optional[pa.Table] = None


class ConfigError(Error, ValueError):
    """A config that cannot be loaded: ``path``, ``line``, ``key`` and every problem found,
    as ``problems``: a list of ``(key path, message)``."""

    def __init__(self, message: str, details: Optional[dict] = None):
        super().__init__(message, details)
        self.line: Optional[int] = self.details.get("line")
        self.key: Optional[str] = self.details.get("key")
        self.problems: list[tuple[str, str]] = [tuple(p) for p in self.details.get("problems", [])]


class InputError(Error, ValueError):
    """Input whose content does not fit the config (a missing channel, a wrong angle step),
    or an argument out of range."""


class ReadError(Error, OSError):
    """A file that could not be read to its end (damaged, truncated, not a recording)."""


class DatasetExistsError(Error, FileExistsError):
    """The recording is in the dataset already: a dataset only grows, nothing was written."""


_KINDS = {
    "config": ConfigError,
    "input": InputError,
    "argument": InputError,
    "read": ReadError,
    "exists": DatasetExistsError,
}


def _error(kind: str, message: str, details_json: str) -> Error:
    return _KINDS.get(kind, Error)(message, json.loads(details_json))


def _call(fn, *args):
    try:
        return fn(*args)
    except _native.NativeError as e:
        kind, message, details = e.args
        raise _error(kind, message, details) from None


def _toml_value(v: Any) -> str:
    """One value as TOML (the right-hand side of ``--set key=value``)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, (str, os.PathLike)):
        # A JSON string is a valid TOML basic string (non-ASCII characters kept as they are:
        # TOML has no surrogate-pair escapes).
        return json.dumps(os.fspath(v), ensure_ascii=False)
    if isinstance(v, Mapping):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} {v!r} as a TOML value")


def _toml_key(k: str) -> str:
    if k and all(c.isascii() and (c.isalnum() or c in "_-") for c in k):
        return k
    return json.dumps(k, ensure_ascii=False)


def _toml_text(config: Mapping[str, Any]) -> str:
    """A config dict as TOML text: top-level scalars first, then one table per section."""
    lines = []
    tables = []
    for k, v in config.items():
        if isinstance(v, Mapping):
            tables.append((k, v))
        else:
            lines.append(f"{_toml_key(k)} = {_toml_value(v)}")

    def table(prefix: str, body: Mapping[str, Any]) -> None:
        sub = []
        lines.append(f"[{prefix}]")
        for k, v in body.items():
            if isinstance(v, Mapping):
                sub.append((f"{prefix}.{_toml_key(k)}", v))
            else:
                lines.append(f"{_toml_key(k)} = {_toml_value(v)}")
        for p, b in sub:
            table(p, b)

    for k, v in tables:
        table(_toml_key(k), v)
    return "\n".join(lines) + "\n"


def _config_args(config: Config) -> tuple[Optional[str], Optional[str], Optional[str]]:
    """``(path, text, origin)`` for the native calls."""
    if config is None:
        return None, None, None
    if isinstance(config, Mapping):
        # Relative file names in the dict (DBC files, secrets) are taken from the working
        # folder; messages name the config "<config dict>".
        return None, _toml_text(config), os.path.join(os.getcwd(), "<config dict>")
    if isinstance(config, (str, os.PathLike)):
        return os.fspath(config), None, None
    raise TypeError(f"config: give a TOML file path or a dict, not {type(config).__name__}")


def _sets(overrides: Optional[Mapping[str, Any]]) -> list[str]:
    if overrides is None:
        return []
    if not isinstance(overrides, Mapping):
        raise TypeError(f"overrides: give a dict of dotted keys, not {type(overrides).__name__}")
    return [f"{k}={_toml_value(v)}" for k, v in overrides.items()]


def _paths(recordings: Union[PathLike, Iterable[PathLike]]) -> list[str]:
    if isinstance(recordings, (str, os.PathLike)):
        return [os.fspath(recordings)]
    paths = [os.fspath(p) for p in recordings]
    if not paths:
        raise InputError("no recording given")
    return paths


def _finish(out):
    """The value of a native output; raises its error with the partial value attached."""
    value, notes, stopped = out
    if isinstance(value, pa.Table):
        value = value.replace_schema_metadata(
            {**(value.schema.metadata or {}), b"frictiond.notes": json.dumps(notes).encode()}
        )
    if stopped is not None:
        err = _error(*stopped)
        err.partial = value if isinstance(value, pa.Table) else None
        raise err
    return value


def analyze(
    path: Union[PathLike, Sequence[PathLike]],
    config: Config = None,
    overrides: Optional[Mapping[str, Any]] = None,
    *,
    layout: Optional[str] = None,
    speed_rpm: Optional[float] = None,
    torque_nm: Optional[float] = None,
) -> pa.Table:
    """Per-cycle results of a trace file, as ``frictiond analyze`` writes them.

    ``path`` is a CSV file (angle-resolved ``wide`` or ``long``, or time-sampled ``time``:
    ``layout``, default ``csv.layout`` of the config) or one or more MDF4 files (``.mf4``,
    ``.mdf``; several for one measurement). ``speed_rpm`` and ``torque_nm`` supply what an
    angle-resolved file lacks. One row per cycle with the fields of the JSON Lines result; the
    notes on the input (ignored columns, partial cycles) are in the schema metadata
    ``frictiond.notes``. A file damaged part way raises :class:`ReadError` whose ``partial``
    holds the cycles before the damage.
    """
    given = [path] if isinstance(path, (str, os.PathLike)) else list(path)
    files = [os.fspath(f) for f in given]
    mdf4 = [f for f in files if f.lower().endswith((".mf4", ".mdf"))]
    csv = [f for f in files if f not in mdf4]
    if len(csv) > 1 or (csv and mdf4) or not files:
        raise InputError("give one CSV file or one or more MDF4 files")
    if config is None:
        raise TypeError("analyze needs a config: a TOML file path or a dict")
    out = _call(
        _native.analyze,
        csv[0] if csv else None,
        mdf4,
        _config_args(config),
        _sets(overrides),
        layout,
        speed_rpm,
        torque_nm,
    )
    return _finish(out)


def replay(
    recording: Union[PathLike, Sequence[PathLike]],
    config: Config = None,
    overrides: Optional[Mapping[str, Any]] = None,
) -> pa.Table:
    """Per-cycle results of recordings through the core: the numbers of ``frictiond replay
    --results``. Several files are one campaign, in order. ``config`` replaces the
    recording's own (the same rig); ``overrides`` change it (a new TDC calibration, say).
    A truncated recording raises :class:`ReadError` with the cycles before its end in
    ``partial``."""
    out = _call(_native.replay, _paths(recording), _config_args(config), _sets(overrides))
    return _finish(out)


@dataclass(frozen=True)
class Traces:
    """Processed (filtered, TDC-aligned, pegged) pressure of one cylinder over cycles.

    ``pressure_bar[i, j]`` is cycle ``cycles[i]`` at crank angle ``angle_deg[j]`` (deg, the
    cylinder's frame, 0 at firing TDC); ``volume_cm3[j]`` the cylinder volume there.
    """

    cylinder: int
    cycles: np.ndarray
    angle_deg: np.ndarray
    pressure_bar: np.ndarray
    volume_cm3: np.ndarray


def traces(
    recording: Union[PathLike, Sequence[PathLike]],
    cylinder: int = 1,
    cycles: Optional[Iterable[int]] = None,
    config: Config = None,
    overrides: Optional[Mapping[str, Any]] = None,
) -> Traces:
    """Processed pressure traces of one cylinder of a replay, as arrays: every cycle, or the
    cycle numbers in ``cycles``."""
    wanted = None if cycles is None else sorted({int(c) for c in cycles})
    out = _call(
        _native.traces,
        _paths(recording),
        _config_args(config),
        _sets(overrides),
        int(cylinder),
        wanted,
    )
    table = _finish(out)
    n = table.num_rows
    if n == 0:
        raise InputError(f"no trace of cylinder {cylinder} in the cycles asked for")
    starts = table.column("angle_start_deg").to_numpy()
    steps = table.column("angle_step_deg").to_numpy()
    p = table.column("pressure_bar").combine_chunks()
    lengths = p.value_lengths().to_numpy()
    if not (np.all(lengths == lengths[0]) and np.all(starts == starts[0]) and np.all(steps == steps[0])):
        raise InputError("the traces differ in angle range: ask for fewer cycles")
    m = int(lengths[0])
    volume = table.column("volume_cm3").combine_chunks()
    return Traces(
        cylinder=int(cylinder),
        cycles=table.column("cycle").to_numpy(),
        angle_deg=starts[0] + steps[0] * np.arange(m),
        pressure_bar=p.flatten().to_numpy().astype(np.float64).reshape(n, m),
        volume_cm3=volume.flatten().to_numpy()[:m].astype(np.float64),
    )


def points(
    recording: Union[PathLike, Sequence[PathLike]],
    config: Config = None,
    overrides: Optional[Mapping[str, Any]] = None,
    *,
    recorded: bool = False,
) -> pa.Table:
    """Operating points of recordings: those a replay finds (``frictiond replay --points``),
    or with ``recorded=True`` those the live run logged (config and overrides then do not
    apply)."""
    out = _call(
        _native.points, _paths(recording), _config_args(config), _sets(overrides), bool(recorded)
    )
    return _finish(out)


def validate(config: Config, overrides: Optional[Mapping[str, Any]] = None) -> dict:
    """Checks a config; returns what it describes (cylinders, displacement, channels, encoder,
    rig). Raises :class:`ConfigError` with every problem and its key path."""
    if config is None:
        raise TypeError("validate needs a config: a TOML file path or a dict")
    return json.loads(_call(_native.validate, _config_args(config), _sets(overrides)))


def export_dataset(
    recording: Union[PathLike, Sequence[PathLike]],
    root: PathLike,
    config: Config = None,
    overrides: Optional[Mapping[str, Any]] = None,
) -> dict:
    """Adds the cycles and points of a replay of the recording(s) to the Hive-partitioned
    dataset at ``root``, as ``frictiond export --dataset`` does (``rig=/campaign=/stage=``,
    files named after the first recording). Raises :class:`DatasetExistsError` before the
    replay when the recording is in the dataset already. Returns the rows written and the
    files."""
    out = _call(
        _native.export_dataset,
        _paths(recording),
        os.fspath(root),
        _config_args(config),
        _sets(overrides),
    )
    return json.loads(_finish(out))
