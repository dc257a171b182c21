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
_Output = tuple[pyarrow.Table, list[str], Optional[tuple[str, str, str]]]
_TextOutput = tuple[str, list[str], Optional[tuple[str, str, str]]]

def analyze(
    csv: Optional[str],
    mdf4: list[str],
    config_path: Optional[str],
    config_text: Optional[str],
    config_origin: Optional[str],
    sets: list[str],
    layout: Optional[str],
    speed_rpm: Optional[float],
    torque_nm: Optional[float],
) -> _Output: ...
def replay(
    recordings: list[str],
    config_path: Optional[str],
    config_text: Optional[str],
    config_origin: Optional[str],
    sets: list[str],
) -> _Output: ...
def traces(
    recordings: list[str],
    config_path: Optional[str],
    config_text: Optional[str],
    config_origin: Optional[str],
    sets: list[str],
    cylinder: Optional[int],
    cycles: Optional[list[int]],
) -> _Output: ...
def points(
    recordings: list[str],
    config_path: Optional[str],
    config_text: Optional[str],
    config_origin: Optional[str],
    sets: list[str],
    recorded: bool,
) -> _Output: ...
def validate(
    config_path: Optional[str],
    config_text: Optional[str],
    config_origin: Optional[str],
    sets: list[str],
) -> str: ...
def export_dataset(
    recordings: list[str],
    root: str,
    config_path: Optional[str],
    config_text: Optional[str],
    config_origin: Optional[str],
    sets: list[str],
) -> _TextOutput: ...
