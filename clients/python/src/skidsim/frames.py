"""A run's output folder as a data frame: ``skidsim.load(run_dir)``.

The samples come from ``samples.parquet`` (typed columns, the values bit for bit as the run
computed them; docs/formats.md), or from ``samples.csv`` for a run recorded without Parquet
(parsed to the same bits). The figures of ``summary.json`` (digest, steps, errors per segment,
faults, ...) come along: as ``df.attrs`` of a pandas frame, and for a polars frame (which has no
attributes of its own) from :func:`load_summary`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Dict, Optional, Union

__all__ = ["load", "load_summary"]


def load_summary(run_dir: Union[str, Path]) -> Dict[str, Any]:
    """``summary.json`` of a run's folder; ``{}`` without one (a run killed before its end)."""
    path = Path(run_dir) / "summary.json"
    if not path.is_file():
        return {}
    with open(path) as f:
        summary = json.load(f)
    if not isinstance(summary, dict):
        raise ValueError(f"{path} is not a run summary")
    return summary


def load(run_dir: Union[str, Path], library: Optional[str] = None) -> Any:
    """The samples of the run in ``run_dir`` as a data frame, one row per step recorded and the
    columns of :data:`skidsim.samples.COLUMNS` then ``step``.

    ``library`` is ``"pandas"`` (the default, with the summary in ``df.attrs``) or ``"polars"``.
    Reads ``samples.parquet`` (needs pyarrow for pandas), else ``samples.csv``."""
    run_dir = Path(run_dir)
    library = library or "pandas"
    if library not in ("pandas", "polars"):
        raise ValueError(f"library={library!r}: pandas or polars")
    parquet, csv = run_dir / "samples.parquet", run_dir / "samples.csv"
    if not parquet.is_file() and not csv.is_file():
        raise FileNotFoundError(f"{run_dir} holds neither samples.parquet nor samples.csv")
    if library == "polars":
        import polars as pl

        if parquet.is_file():
            return pl.read_parquet(parquet)
        return pl.read_csv(csv, infer_schema_length=0).cast(_csv_types(pl))
    import pandas as pd

    if parquet.is_file():
        df = pd.read_parquet(parquet)
    else:
        df = pd.read_csv(csv, dtype={"faults": "uint32", "step": "int64"}, **_exact_floats(pd))
        df = df.astype({c: "float64" for c in df.columns if c not in ("faults", "step")})
    df.attrs.update(load_summary(run_dir))
    return df


def _exact_floats(pd: Any) -> Dict[str, str]:
    """The option of ``pandas.read_csv`` that parses each text back to the bits it was printed
    from: ``float_precision="round_trip"`` before pandas 3, where it became the default (and the
    option deprecated)."""
    return {} if int(pd.__version__.split(".")[0]) >= 3 else {"float_precision": "round_trip"}


def _csv_types(pl: Any) -> Dict[str, Any]:
    """The columns' types of samples.parquet, for a samples.csv read as text by polars."""
    from .samples import COLUMNS

    types = {c: pl.Float64 for c in COLUMNS}
    types.update(faults=pl.UInt32, step=pl.Int64)
    return types
