"""The native module of the frictiond package; use the functions of `frictiond` instead."""

from typing import Optional

import pyarrow

__all__ = [
    "NativeError",
    "VERSION",
    "analyze",
    "export_dataset",
    "points",
    "replay",
    "traces",
    "validate",
]

VERSION: str

class NativeError(Exception):
    """`(kind, message, details_json)`; the package raises its own exception classes."""

# (value, notes, stopped_by): stopped_by is None or (kind, message, details_json).
# A TOML file, TOML text (a dict) with the path that names it in messages, or neither.
_Config = tuple[Optional[str], Optional[str], Optional[str]]
_Output = tuple[pyarrow.Table, list[str], Optional[tuple[str, str, str]]]
_TextOutput = tuple[str, list[str], Optional[tuple[str, str, str]]]

def analyze(
    csv: Optional[str],
    mdf4: list[str],
    config: _Config,
    sets: list[str],
    layout: Optional[str],
    speed_rpm: Optional[float],
    torque_nm: Optional[float],
) -> _Output: ...
def replay(
    recordings: list[str],
    config: _Config,
    sets: list[str],
) -> _Output: ...
def traces(
    recordings: list[str],
    config: _Config,
    sets: list[str],
    cylinder: Optional[int],
    cycles: Optional[list[int]],
) -> _Output: ...
def points(
    recordings: list[str],
    config: _Config,
    sets: list[str],
    recorded: bool,
) -> _Output: ...
def validate(
    config: _Config,
    sets: list[str],
) -> str: ...
def export_dataset(
    recordings: list[str],
    root: str,
    config: _Config,
    sets: list[str],
) -> _TextOutput: ...
