"""Type stubs of hevsweep's native module (python/src/lib.rs). Call the package's functions
(hevsweep.run, ...), which wrap these into DataFrames."""

from os import PathLike
from typing import Any, Callable, Optional, Sequence, Union

__version__: str

class InputError(ValueError): ...
class UsageError(ValueError): ...
class OutputError(OSError): ...
class DeviceError(RuntimeError): ...
class InternalError(RuntimeError): ...

class ArrowTable:
    """A table handed to Python through the Arrow C data interface."""

    num_rows: int
    column_names: list[str]
    def __arrow_c_array__(self, requested_schema: Optional[object] = None) -> tuple[object, object]: ...

_Path = Union[str, PathLike[str]]
_Progress = Optional[Callable[[int, Optional[int], str], Any]]

def keys() -> list[dict[str, Any]]: ...
def design_info(path: _Path, overrides: Optional[dict[str, Any]] = None) -> dict[str, Any]: ...
def run(
    path: _Path,
    overrides: Optional[dict[str, Any]] = None,
    variants: Optional[dict[str, Any]] = None,
    cycles: Sequence[_Path] = ...,
    settings: Optional[dict[str, Any]] = None,
    backend: str = "auto",
    progress: _Progress = None,
    chunk: int = 256,
) -> ArrowTable: ...
def sweep(
    path: _Path,
    study_args: dict[str, Any],
    overrides: Optional[dict[str, Any]] = None,
    cycles: Sequence[_Path] = ...,
    settings: Optional[dict[str, Any]] = None,
    backend: str = "auto",
    progress: _Progress = None,
) -> dict[str, Any]: ...
def merge(dirs: Sequence[_Path], out: _Path, force: bool = False, discard_unfinished: bool = False) -> dict[str, Any]: ...
def trace(
    path: _Path,
    overrides: Optional[dict[str, Any]] = None,
    variant: int = 0,
    cycle: Optional[_Path] = None,
    settings: Optional[dict[str, Any]] = None,
    backend: str = "auto",
) -> tuple[ArrowTable, ArrowTable, Optional[str]]: ...
def front(values: Sequence[Sequence[float]], maximise: Sequence[bool]) -> list[int]: ...
def objective(spec: str) -> tuple[str, bool]: ...
def uf(km: float, dn_km: float = 800.0) -> float: ...
def aging(
    c_rate: float,
    temp_c: float,
    c_nom: float = 1.0,
    t_nom_c: float = 25.0,
    capacity_ah: float = 2.3,
    eol_pct: float = 20.0,
    throughput_directions: float = 2.0,
) -> dict[str, Any]: ...
def cell(path: _Path, c_rate: float, charge: bool = False, overrides: Optional[dict[str, Any]] = None) -> dict[str, Any]: ...
def parquet_as_csv(path: _Path) -> str: ...
def read_table(path: _Path) -> ArrowTable: ...
