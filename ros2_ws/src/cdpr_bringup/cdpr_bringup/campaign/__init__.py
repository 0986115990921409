"""Robustness campaigns: many sampled closed-loop runs on Dask distributed (issue 14).

spec (campaign YAML) -> sampling (one scenario per sample id, deterministic) -> runner (in-process
closed loop + the metrics of cdpr_bringup.evaluation.metrics) -> store (one Parquet file per sample) ->
report (summary figures). execute runs the samples on a Dask LocalCluster or an existing scheduler.
"""
