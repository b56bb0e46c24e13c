"""hevsweep from Python: design-space sweeps of a P4 plug-in hybrid with an aging-aware ECMS.

The same library as the ``hevsweep`` command line, called in process::

    import hevsweep as hs

    base = hs.Design.load("designs/renegade_4xe.toml")
    bigger = base.with_(**{"battery.n_parallel": 14})
    df = hs.run(bigger, variants={"battery.n_series": [96, 112, 128]})
    study = hs.sweep("designs/pack_sizing.toml", out="out/pack")
    study.front

Tables come back as polars DataFrames (``.to_pandas()`` for pandas, ``.to_arrow()`` for Arrow),
with the columns and types of the CLI's results files. Simulations run with the GIL released;
Ctrl-C interrupts them (a study keeps its finished batches: ``resume=True`` continues it), and
``progress`` takes a callback ``f(done, total, message)`` or ``True`` for a progress bar.

Errors are exceptions with the CLI's messages: :class:`InputError` (a design, cycle or map;
a ``ValueError``), :class:`UsageError` (an argument; a ``ValueError``), :class:`OutputError`
(an ``OSError``), :class:`DeviceError` and :class:`InternalError` (``RuntimeError``).
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
import weakref
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Optional, Sequence, Union

import numpy as np
import polars as pl
import pyarrow as pa

from . import _native
from ._native import DeviceError, InputError, InternalError, OutputError, UsageError

__version__: str = _native.__version__

__all__ = [
    "Design",
    "Study",
    "run",
    "sweep",
    "merge",
    "trace",
    "keys",
    "uf",
    "aging",
    "cell",
    "front",
    "InputError",
    "UsageError",
    "OutputError",
    "DeviceError",
    "InternalError",
]

PathLike = Union[str, "os.PathLike[str]"]
Progress = Union[None, bool, Callable[[int, Optional[int], str], Any]]

#: The front's objectives of a run without its own: the study's default pair, else these.
_FALLBACK_OBJECTIVES = ("fuel_l_per_100km:min", "cycles_to_eol:max")


def keys() -> pl.DataFrame:
    """Every design key: ``key``, ``unit``, ``sweepable`` and ``meaning`` (``hevsweep keys``)."""
    return pl.DataFrame(
        _native.keys(),
        schema={"key": pl.Utf8, "unit": pl.Utf8, "sweepable": pl.Boolean, "meaning": pl.Utf8},
    )


class Design:
    """A design file with overrides by key: what ``hevsweep run DESIGN`` reads, with some of
    its values replaced (``with_``). The file is read (and checked) when the design is made;
    relative paths inside it resolve against its folder, as on the command line.
    """

    __slots__ = ("_path", "_overrides", "_info")

    def __init__(self, path: PathLike, overrides: Optional[Mapping[str, Any]] = None):
        self._path = os.path.abspath(os.fspath(path))
        self._overrides = dict(overrides or {})
        self._info = _native.design_info(self._path, self._overrides or None)

    @classmethod
    def load(cls, path: PathLike) -> "Design":
        """The design in ``path`` (a TOML design file)."""
        return cls(path)

    def with_(self, overrides: Optional[Mapping[str, Any]] = None, **by_key: Any) -> "Design":
        """A copy with keys set: ``d.with_(**{"battery.n_parallel": 14})`` or
        ``d.with_({"battery.n_parallel": 14})``. Any design key (:func:`keys`) may be set,
        ``procedure.kind`` and ``controller.kind`` included; the result is checked as the file
        with those values would be."""
        merged = dict(self._overrides)
        merged.update(overrides or {})
        merged.update(by_key)
        return Design(self._path, merged)

    @property
    def path(self) -> Path:
        return Path(self._path)

    @property
    def name(self) -> str:
        return self._info["name"]

    @property
    def overrides(self) -> dict:
        return dict(self._overrides)

    @property
    def variants(self) -> int:
        """How many variants the design defines (its sweep's, or its list's)."""
        return self._info["variants"]

    @property
    def has_sweep(self) -> bool:
        return self._info["has_sweep"]

    @property
    def axes(self) -> list:
        """The keys its ``[sweep.axes]`` sweeps."""
        return list(self._info["axes"])

    @property
    def objectives(self) -> Optional[list]:
        """Its ``[sweep.pareto] objectives`` ("column:min|max"), or None."""
        o = self._info["objectives"]
        return None if o is None else list(o)

    @property
    def procedure(self) -> str:
        return self._info["procedure"]

    @property
    def controller(self) -> str:
        return self._info["controller"]

    def __getitem__(self, key: str) -> Any:
        """The base design's value of a parameter key (or an override's)."""
        if key in self._overrides:
            return self._overrides[key]
        base = self._info["base"]
        if key in base:
            return base[key]
        raise KeyError(key)

    def __repr__(self) -> str:
        extra = f", overrides={self._overrides!r}" if self._overrides else ""
        return f"Design({self._path!r}{extra})"


def _design(design: Union[Design, PathLike]) -> Design:
    return design if isinstance(design, Design) else Design(design)


def _frame(table: Any) -> pl.DataFrame:
    """A native Arrow table as a polars DataFrame (through the Arrow C data interface)."""
    return pl.from_arrow(pa.record_batch(table))


_SETTINGS = ("procedure", "dn_km", "controller", "soc_points", "soc_grid", "soc_target")


def _settings(**kw: Any) -> dict:
    """The procedure and controller arguments of a native call (None: the design's)."""
    out = {k: None for k in _SETTINGS}
    out.update(kw)
    if out["soc_grid"] is not None:
        out["soc_grid"] = tuple(float(x) for x in out["soc_grid"])
    return out


def _paths(cycles: Union[None, PathLike, Iterable[PathLike]]) -> list:
    if cycles is None:
        return []
    if isinstance(cycles, (str, os.PathLike)):
        return [os.fspath(cycles)]
    return [os.fspath(c) for c in cycles]


def _progress(progress: Progress) -> Optional[Callable[[int, Optional[int], str], Any]]:
    """The callback of a ``progress`` argument: True is a tqdm bar when tqdm is installed, else
    a line on stderr."""
    if progress is None or progress is False:
        return None
    if callable(progress):
        return progress
    try:
        from tqdm.auto import tqdm  # type: ignore
    except ImportError:
        tqdm = None
    if tqdm is not None:
        bar = tqdm(unit="variant")

        def update(done: int, total: Optional[int], message: str) -> None:
            if total is not None and bar.total != total:
                bar.total = total
            bar.n = done
            bar.set_description_str(message, refresh=False)
            bar.refresh()

        weakref.finalize(update, bar.close)
        return update

    def line(done: int, total: Optional[int], message: str) -> None:
        of = f"/{total}" if total is not None else ""
        print(f"\rhevsweep: {done}{of} {message}", end="", file=sys.stderr, flush=True)

    return line


def _variant_columns(variants: Any) -> dict:
    """Variants (a polars or pandas DataFrame, a pyarrow Table or a dict of columns) as the
    native call's keys, column-major values and names (a ``name`` column, when present)."""
    if isinstance(variants, pl.DataFrame):
        cols = {c: variants[c].to_list() for c in variants.columns}
    elif isinstance(variants, pa.Table):
        cols = variants.to_pydict()
    elif hasattr(variants, "to_dict") and hasattr(variants, "columns"):  # pandas
        cols = {str(c): list(variants[c]) for c in variants.columns}
    elif isinstance(variants, Mapping):
        cols = {str(k): list(v) if not isinstance(v, (int, float)) else [v] for k, v in variants.items()}
    else:
        raise UsageError(
            "variants: expected a DataFrame (polars or pandas), a pyarrow Table or a dict of columns"
        )
    names = cols.pop("name", None)
    keys_ = list(cols)
    columns = []
    for k in keys_:
        try:
            columns.append([float(x) for x in cols[k]])
        except (TypeError, ValueError):
            raise UsageError(f"variants: column {k} holds a value that is not a number") from None
    return {
        "keys": keys_,
        "columns": columns,
        "names": None if names is None else [str(n) for n in names],
        "integer": {k: all(isinstance(x, int) and not isinstance(x, bool) for x in cols[k]) for k in keys_},
        "values": cols,
    }


def front(
    df: pl.DataFrame, objectives: Sequence[str], by: Optional[str] = None
) -> pl.Series:
    """A boolean Series: the rows on the Pareto front of ``objectives`` ("column:min|max",
    two or three), among the rows that followed the trace (``unmet_steps`` 0) with finite
    objective values; within each value of ``by`` (a column such as ``cycle``) when given."""
    parsed = [_native.objective(o) for o in objectives]
    missing = [c for c, _ in parsed if c not in df.columns]
    if missing:
        raise UsageError(
            f"objectives: {', '.join(missing)} not a column of these results (its columns: {', '.join(df.columns)})"
        )
    ok = pl.lit(True)
    if "unmet_steps" in df.columns:
        ok = pl.col("unmet_steps") == 0
    for c, _ in parsed:
        ok = ok & pl.col(c).cast(pl.Float64).is_finite().fill_null(False)
    eligible = df.select(ok.alias("ok"))["ok"].to_numpy()
    groups = [None] if by is None else df[by].unique(maintain_order=True).to_list()
    on = np.zeros(df.height, dtype=bool)
    for g in groups:
        mask = eligible if by is None else eligible & (df[by] == g).to_numpy()
        idx = np.flatnonzero(mask)
        if len(idx) == 0:
            continue
        values = [df[c].cast(pl.Float64).to_numpy()[idx].tolist() for c, _ in parsed]
        on[idx[_native.front(values, [m for _, m in parsed])]] = True
    return pl.Series("on_front", on, dtype=pl.Boolean)


def _objectives_for(df: pl.DataFrame, given: Optional[Sequence[str]], design: Design) -> list:
    if given:
        return list(given)
    for cand in (design.objectives, ["fuel_corr_g:min", "cycles_to_eol:max"], list(_FALLBACK_OBJECTIVES)):
        if cand and all(_native.objective(o)[0] in df.columns for o in cand):
            return list(cand)
    return list(_FALLBACK_OBJECTIVES)


def run(
    design: Union[Design, PathLike],
    variants: Any = None,
    cycles: Union[None, PathLike, Iterable[PathLike]] = None,
    procedure: Optional[str] = None,
    controller: Optional[str] = None,
    backend: str = "auto",
    *,
    dn_km: Optional[float] = None,
    soc_points: Optional[int] = None,
    soc_grid: Optional[tuple] = None,
    soc_target: Optional[float] = None,
    objectives: Optional[Sequence[str]] = None,
    progress: Progress = None,
    chunk: int = 256,
) -> pl.DataFrame:
    """Every variant over each cycle, as ``hevsweep run`` computes them: one row per variant and
    cycle, the columns and types of its results file (cycle-major, as results.csv).

    ``variants``: a DataFrame (or dict of columns) whose columns are design keys (and an
    optional ``name``), one variant per row over the design's base; None: the design's own
    variants. Each key column is also in the result under its key's name (integers stay
    integers), and ``on_front`` marks the Pareto front of ``objectives`` (the design's
    ``[sweep.pareto]``, else fuel against cycles to end of life) within each cycle.

    A design with a ``[sweep]`` and no ``variants`` runs as :func:`sweep` would, in a
    temporary folder. ``procedure`` ("single" or "wltp"), ``controller`` ("ecms" or "dp"),
    ``dn_km`` and the DP's ``soc_points``, ``soc_grid`` and ``soc_target`` override the
    design's; ``backend`` is "auto", "cpu" or "gpu".
    """
    d = _design(design)
    options = dict(
        procedure=procedure,
        dn_km=dn_km,
        controller=controller,
        soc_points=soc_points,
        soc_grid=soc_grid,
        soc_target=soc_target,
    )
    if variants is None and d.has_sweep:
        study = sweep(d, cycles=cycles, backend=backend, objectives=objectives, progress=progress, **options)
        return study.results
    given = None if variants is None else _variant_columns(variants)
    native_variants = None if given is None else {k: given[k] for k in ("keys", "columns", "names")}
    table = _native.run(
        str(d.path),
        d.overrides or None,
        native_variants,
        _paths(cycles),
        _settings(**options),
        backend,
        _progress(progress),
        chunk,
    )
    df = _frame(table)
    if given is not None and df.height:
        idx = df["variant"].to_list()
        extra = []
        for k in given["keys"]:
            if k in df.columns:
                continue
            vals = given["values"][k]
            dtype = pl.Int64 if given["integer"][k] else pl.Float64
            extra.append(pl.Series(k, [vals[i] for i in idx], dtype=dtype))
        if extra:
            df = df.with_columns(extra)
    df = df.with_columns(front(df, _objectives_for(df, objectives, d), by="cycle"))
    return df


class Study:
    """A study's output folder (``hevsweep sweep --out``): its ``results`` (every row, with
    ``on_front``), its ``front`` (pareto's rows) and its ``summary`` (summary.json)."""

    def __init__(self, out: PathLike, summary: Optional[dict] = None, _temporary: bool = False):
        self.out = Path(out)
        self._summary = summary
        self._results: Optional[pl.DataFrame] = None
        self._front: Optional[pl.DataFrame] = None
        if _temporary:
            weakref.finalize(self, shutil.rmtree, str(self.out), True)

    @property
    def summary(self) -> dict:
        if self._summary is None:
            import json

            self._summary = json.loads((self.out / "summary.json").read_text())
        return self._summary

    def _table(self, stem: str) -> pl.DataFrame:
        pq = self.out / f"{stem}.parquet"
        if pq.exists():
            # Decoded by Arrow from the memory-mapped file, handed to polars without a copy.
            import pyarrow.parquet as papq

            return pl.from_arrow(papq.read_table(pq, memory_map=True))
        csv = self.out / f"{stem}.csv"
        if csv.exists():
            return _frame(_native.read_table(str(csv)))
        raise OutputError(f"{self.out}: no {stem}.parquet or {stem}.csv (is it a finished study?)")

    @property
    def front(self) -> pl.DataFrame:
        """The front's rows (pareto.parquet, or pareto.csv)."""
        if self._front is None:
            self._front = self._table("pareto")
        return self._front

    @property
    def results(self) -> pl.DataFrame:
        """Every row (results.parquet, or results.csv) with ``on_front``."""
        if self._results is None:
            df = self._table("results")
            keys_on = self.front.select("variant", "cycle").with_columns(pl.lit(True).alias("on_front"))
            df = df.join(keys_on, on=["variant", "cycle"], how="left", maintain_order="left")
            self._results = df.with_columns(pl.col("on_front").fill_null(False))
        return self._results

    def scan(self) -> pl.LazyFrame:
        """results.parquet as a polars LazyFrame: filters and column choices are pushed into
        the reading, for studies larger than memory (without ``on_front``)."""
        pq = self.out / "results.parquet"
        if not pq.exists():
            raise OutputError(f"{self.out}: no results.parquet (run the study with format='parquet' or 'both')")
        return pl.scan_parquet(pq)

    @property
    def report_html(self) -> Path:
        return self.out / "report.html"

    def __repr__(self) -> str:
        return f"Study({str(self.out)!r})"


def sweep(
    design: Union[Design, PathLike],
    out: Optional[PathLike] = None,
    shard: Optional[str] = None,
    resume: bool = False,
    *,
    force: bool = False,
    discard_unfinished: bool = False,
    limit: Optional[int] = None,
    batch_size: Optional[int] = None,
    device_batch: Optional[int] = None,
    objectives: Optional[Sequence[str]] = None,
    format: str = "parquet",
    cycles: Union[None, PathLike, Iterable[PathLike]] = None,
    weights: Optional[Sequence[float]] = None,
    procedure: Optional[str] = None,
    controller: Optional[str] = None,
    backend: str = "auto",
    dn_km: Optional[float] = None,
    soc_points: Optional[int] = None,
    soc_grid: Optional[tuple] = None,
    soc_target: Optional[float] = None,
    progress: Progress = None,
) -> Study:
    """A study as ``hevsweep sweep`` runs it, into ``out`` (None: a temporary folder, removed
    with the returned :class:`Study`). ``shard`` is "K/N" (or "env"); ``resume`` continues an
    interrupted run in ``out``; ``force`` replaces a finished one; ``format`` is "parquet"
    (the default here), "csv" or "both"."""
    d = _design(design)
    temporary = out is None
    if temporary:
        out = tempfile.mkdtemp(prefix="hevsweep-study-")
    args = {
        "out": os.fspath(out),
        "shard": shard,
        "resume": resume,
        "force": force or temporary,
        "discard_unfinished": discard_unfinished,
        "limit": limit,
        "batch_size": batch_size,
        "device_batch": device_batch,
        "objectives": None if objectives is None else list(objectives),
        "format": format,
        "weights": [float(w) for w in (weights or [])],
    }
    settings = _settings(
        procedure=procedure,
        dn_km=dn_km,
        controller=controller,
        soc_points=soc_points,
        soc_grid=soc_grid,
        soc_target=soc_target,
    )
    try:
        summary = _native.sweep(
            str(d.path), args, d.overrides or None, _paths(cycles), settings, backend, _progress(progress)
        )
    except BaseException:
        if temporary:
            shutil.rmtree(out, ignore_errors=True)
        raise
    return Study(out, summary, _temporary=temporary)


def merge(dirs: Iterable[PathLike], out: PathLike, force: bool = False) -> Study:
    """Joins the folders of ``sweep(shard=...)`` runs into ``out`` as one unsharded run writes it
    (``hevsweep merge``)."""
    summary = _native.merge([os.fspath(x) for x in dirs], os.fspath(out), force)
    return Study(out, summary)


def trace(
    design: Union[Design, PathLike],
    variant: int = 0,
    cycle: Optional[PathLike] = None,
    procedure: Optional[str] = None,
    controller: Optional[str] = None,
    backend: str = "auto",
    *,
    with_row: bool = False,
):
    """One variant step by step (``hevsweep trace``): the step table. Under the WLTP procedure
    it is the whole charge-depleting test. With ``with_row``: ``(steps, row, note)``, the
    variant's results row and what was driven."""
    d = _design(design)
    steps, row, note = _native.trace(
        str(d.path),
        d.overrides or None,
        variant,
        None if cycle is None else os.fspath(cycle),
        _settings(procedure=procedure, controller=controller),
        backend,
    )
    steps = _frame(steps)
    if with_row:
        return steps, _frame(row), note
    return steps


def uf(km: float, dn_km: float = 800.0) -> float:
    """The WLTP utility factor at ``km`` (Sub-Annex 8 Appendix 5; ``dn_km`` 800 for EU
    2017/1151, 2200 for Euro 6e-bis)."""
    return _native.uf(km, dn_km)


def aging(
    c_rate: float,
    temp_c: float,
    c_nom: float = 1.0,
    t_nom_c: float = 25.0,
    capacity_ah: float = 2.3,
    eol_pct: float = 20.0,
    throughput_directions: int = 2,
) -> dict:
    """The aging law for one cell at constant C-rate and temperature (``hevsweep aging``):
    ``b_factor``, ``gamma_ah``, ``severity``, ``equivalent_full_cycles`` and the inputs.
    ``throughput_directions``: 2, the throughput counts charge moved both ways (one full cycle
    moves twice the capacity); 1, the charge drawn only. Inputs outside the fitted ranges give a
    ``UserWarning``."""
    return _native.aging(c_rate, temp_c, c_nom, t_nom_c, capacity_ah, eol_pct, float(throughput_directions))


def cell(design: Union[Design, PathLike], c_rate: float, charge: bool = False) -> dict:
    """One cell of the design under constant current from rest in 1 s steps (``hevsweep cell
    --json``): ``soc``, ``voltage_v``, ``ah`` per step, ``total_ah`` and ``stop_reason``."""
    d = _design(design)
    return _native.cell(str(d.path), c_rate, charge, d.overrides or None)
