"""Campaign results: one small Parquet file per finished sample, atomically renamed.

DIR/campaign.yaml   the spec of the campaign (a rerun with another spec is refused)
DIR/rows/sample-NNNNNN.parquet   one row; written to a temporary name, then os.replace'd, so a
                    crash loses only the samples in flight and a sample is never present twice
DIR/results.parquet every row, sorted by sample (rewritten at the end of each campaign run;
                    read_results() rebuilds it from rows/ and works without it)
"""

from __future__ import annotations

import math
import os
import uuid
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from ..evaluation import metrics as M

ROWS = "rows"
RESULTS = "results.parquet"
INT_COLUMNS = {
    "sample",
    "seed",
    "campaign_seed",
    "collided_cable",
    "identified_cable",
    "target_cable",
    "placement_attempts",
    "false_alarm_events",
    "false_alarm_steps",
    "wrong_cable_steps",
    "commanded_violations",
    "applied_violations",
    "applied_violations_held",
    "qp_failures",
    "control_ticks",
    "deadline_misses",
    "stale_inputs",
    "clf_constraint_violations",
    "commanded_unmatched",
    "applied_unmatched",
}
BOOL_COLUMNS = {"management", "settled", "identification_correct", "supervisor_limited", "withdraw", "contact_planned"}
STRING_COLUMNS = {
    "status",
    "note",
    "controller",
    "sensing_mode",
    "worker",
    "contact_source",
    "wrapped_cables",
    "error_source",
    "ambiguous_cables",
}


def column_type(name: str, value: Any) -> pa.DataType:
    """Arrow type of a row column (fixed per name so that every sample file has the same schema)."""
    if name in STRING_COLUMNS or (name not in INT_COLUMNS | BOOL_COLUMNS and isinstance(value, str)):
        return pa.string()
    if name in BOOL_COLUMNS:
        return pa.bool_()
    if name in INT_COLUMNS:
        return pa.int64()
    return pa.float64()


def _cell(value: Any, kind: pa.DataType) -> Any:
    if value is None:
        return None
    if kind == pa.float64():
        return float(value)
    if kind == pa.int64():
        return None if isinstance(value, float) and not math.isfinite(value) else int(value)
    if kind == pa.bool_():
        return bool(value)
    return str(value)


def row_table(row: dict[str, Any]) -> pa.Table:
    """One row -> a one-row Arrow table with the fixed column types."""
    fields = [pa.field(k, column_type(k, v)) for k, v in row.items()]
    return pa.Table.from_pylist([{f.name: _cell(row[f.name], f.type) for f in fields}], schema=pa.schema(fields))


def sample_path(out: Path, sample: int) -> Path:
    return Path(out) / ROWS / f"sample-{sample:06d}.parquet"


def write_row(out: Path, row: dict[str, Any]) -> Path:
    """Write the row of sample row['sample'] atomically (temporary file + os.replace)."""
    final = sample_path(out, int(row["sample"]))
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.with_name(f".{final.name}.{uuid.uuid4().hex}.tmp")
    pq.write_table(row_table(row), tmp)
    os.replace(tmp, final)
    return final


def finished_samples(out: Path) -> set[int]:
    """Sample ids with a row on disk."""
    rows = Path(out) / ROWS
    if not rows.is_dir():
        return set()
    return {int(p.stem.split("-")[1]) for p in rows.glob("sample-*.parquet")}


def read_results(out: Path) -> pa.Table:
    """Every row of a campaign directory as one table sorted by sample (from rows/)."""
    files = sorted((Path(out) / ROWS).glob("sample-*.parquet"))
    if not files:
        raise FileNotFoundError(
            f"campaign directory {out}: no results (rows/sample-*.parquet); run `cdpr campaign` first"
        )
    table = pa.concat_tables([pq.read_table(f) for f in files], promote_options="default")
    return table.sort_by("sample")


def consolidate(out: Path) -> Path:
    """Write DIR/results.parquet from rows/ (atomically) and return its path."""
    table = read_results(out)
    final = Path(out) / RESULTS
    tmp = final.with_name(f".{RESULTS}.{uuid.uuid4().hex}.tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, final)
    return final


METRIC_COLUMNS: tuple[str, ...] = M.METRIC_KEYS


def column(table: pa.Table, name: str, default: Any = None) -> list:
    return table.column(name).to_pylist() if name in table.column_names else [default] * table.num_rows
