"""One campaign sample: draw it, run it in process, return its Parquet row.

The run is :func:`cdpr_bringup.evaluation.inprocess.run_scenario` (the one in-process runner, shared
with the eps x eps_bar sweep): the metrics of `cdpr run` applied to the topics the nodes would publish,
so a row and the metrics.json of an exported run carry the same values under the same names.
"""

from __future__ import annotations

import math
import os
import socket
import time
import traceback
from typing import Any

from cdpr_model.scenario import scenario_from_dict
from cdpr_sim.sensing import sensing_config_from_dict

from ..evaluation import metrics as M
from ..evaluation.inprocess import LoopSpec, run_scenario
from .sampling import STATUS_ERROR, STATUS_OK, Sample, draw_sample
from .spec import spec_from_dict


# ---- rows -----------------------------------------------------------------------------------------
def _num(value: Any) -> float:
    return float("nan") if value is None else float(value)


def row_from_metrics(metrics: dict[str, Any]) -> dict[str, Any]:
    """Campaign columns named in issue 14, derived from a metrics dict (SI units, 0 = no cable,
    NaN = undefined)."""
    wrap_contact = metrics.get("contact_source") == "wrap"
    latency = metrics.get("detection_latency_ms")
    return {
        "collided_cable": int(metrics["collided_cable"]) if wrap_contact and metrics.get("collided_cable") else 0,
        "identified_cable": int(metrics["identified_cable"] or 0),
        "detection_latency_s": _num(latency) / 1e3,
        "max_position_error_m": _num(metrics.get("max_position_error_mm")) / 1e3,
        "max_orientation_error_rad": math.radians(_num(metrics.get("max_orientation_error_deg"))),
        "peak_obstacle_force_n": _num(metrics.get("peak_obstacle_force_n")),
        "applied_max_excess_n": _num(metrics.get("applied_max_excess_n")),
    }


def evaluate_sample(spec_raw: dict, sample_id: int) -> dict[str, Any]:
    """Draw sample `sample_id` of the campaign, run it and return its row (a flat dict).

    Statuses: ok, infeasible_trajectory / placement_failed (not run), error (the run raised;
    the message is in `note`). Runs on a Dask worker; depends only on (spec, sample id).
    """
    start, cpu_start = time.perf_counter(), time.process_time()
    spec = spec_from_dict(spec_raw)
    sample: Sample = draw_sample(spec, sample_id)
    row: dict[str, Any] = {
        "sample": sample_id,
        "seed": sample.seed,
        "campaign_seed": spec.seed,
        "status": sample.status,
        "note": sample.note,
        "controller": sample.controller,
        "management": sample.management,
        "sensing_mode": sample.sensing_mode,
        **{f"sensing_{k}": v for k, v in sample.sensing.items() if k not in ("mode", "seed")},
        **sample.params,
    }
    if sample.status == STATUS_OK:
        try:
            scenario = scenario_from_dict(sample.scenario, source=sample.scenario["name"])
            sensing = sensing_config_from_dict(sample.sensing)  # mode + the sample's seed, as the plant node reads it
            metrics = run_scenario(scenario, LoopSpec(sample.controller, sample.management, sensing=sensing))
            row.update({k: metrics.get(k) for k in M.METRIC_KEYS})
            row.update(row_from_metrics(metrics))
            row["supervisor_limited"] = metrics["supervisor_limited"]
        except Exception as exc:  # noqa: BLE001 - a failing sample is a row, not a lost campaign
            row.update(
                status=STATUS_ERROR, note=f"{type(exc).__name__}: {exc} | {traceback.format_exc(limit=3)[-400:]}"
            )
    row["wall_time_s"] = time.perf_counter() - start
    row["cpu_time_s"] = time.process_time() - cpu_start  # of the worker process (> wall_time_s: other threads)
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    return row
