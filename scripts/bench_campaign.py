#!/usr/bin/env python3
"""Campaign throughput: samples per second per worker and the speed-up from 1 to 2 workers.

Runs the same SAMPLES samples of a campaign spec (default campaigns/contact.yaml) on a Dask
LocalCluster of 1 and then of 2 single-threaded worker processes; each cluster is warmed up first
(every worker imports the stack and runs one sample that is not counted) and the time from the
first submit to the last result is measured, REPEAT times. Rows are computed but not stored.
Writes bench/raw/campaign.json (figures in the results.json format of scripts/bench_common.py)
for the integrator to merge; goal: speed-up >= 1.7.

    python scripts/bench_campaign.py [--spec campaigns/contact.yaml] [--samples 40] [--repeat 2]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_common import ROOT, Goal, figure, load_average, machine, this_command, write_raw

SPEEDUP_GOAL = Goal(">= 1.7", "median", ">=", 1.7)  # campaign speed-up from 1 to 2 workers


def timed_batch(client, raw: dict, ids: list[int], rows: list[dict]) -> float:
    """Seconds from the first submit to the last result; the rows are appended to `rows`."""
    from distributed import wait

    from cdpr_bringup.campaign.runner import evaluate_sample

    start = time.perf_counter()
    futures = [client.submit(evaluate_sample, raw, i, pure=False) for i in ids]
    wait(futures)
    elapsed = time.perf_counter() - start
    bad = [f for f in futures if f.status != "finished"]
    if bad:
        raise RuntimeError(f"{len(bad)} samples failed: {bad[0].exception()}")
    rows += client.gather(futures)
    return elapsed


def measure(workers: int, raw: dict, ids: list[int], repeat: int, rows: list[dict]) -> list[float]:
    from distributed import Client

    from cdpr_bringup.campaign.execute import local_cluster
    from cdpr_bringup.campaign.runner import evaluate_sample

    with local_cluster(workers) as cluster, Client(cluster) as client:
        warm = [
            client.submit(evaluate_sample, raw, raw["samples"] + w, pure=False, workers=[addr])
            for w, addr in enumerate(client.scheduler_info()["workers"])
        ]
        client.gather(warm)
        return [timed_batch(client, raw, ids, rows) for _ in range(repeat)]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--spec", default=str(ROOT / "campaigns" / "contact.yaml"))
    parser.add_argument("--samples", type=int, default=40)
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--out", default=None, help="JSON path (default bench/raw/campaign.json)")
    args = parser.parse_args()
    raw = yaml.safe_load(Path(args.spec).read_text())
    ids = list(range(args.samples))
    load = load_average()
    rows1: list[dict] = []
    rows2: list[dict] = []
    one = measure(1, raw, ids, args.repeat, rows1)
    two = measure(2, raw, ids, args.repeat, rows2)
    best1, best2 = min(one), min(two)
    per_worker_1 = [args.samples / t for t in one]
    per_worker_2 = [args.samples / t / 2 for t in two]
    speedup = best1 / best2
    cmd = this_command()
    figures = [
        figure(
            "campaign_samples_per_second_per_worker",
            "1 worker",
            "1/s",
            per_worker_1,
            command=cmd,
            load=load,
            notes=f"{args.samples} samples of {Path(args.spec).name}, LocalCluster, threads_per_worker=1",
        ),
        figure(
            "campaign_samples_per_second_per_worker",
            "2 workers",
            "1/s",
            per_worker_2,
            command=cmd,
            load=load,
            notes=f"{args.samples} samples of {Path(args.spec).name}, LocalCluster, threads_per_worker=1",
        ),
        figure(
            "campaign_speedup_1_to_2_workers",
            "LocalCluster",
            "-",
            [speedup],
            goal=SPEEDUP_GOAL,
            command=cmd,
            load=load,
            notes=f"best of {args.repeat}: 1 worker {best1:.2f} s, 2 workers {best2:.2f} s; cpu_count {os.cpu_count()}",
        ),
    ]
    for label, rows in (("1 worker", rows1), ("2 workers", rows2)):
        figures.append(
            figure(
                "campaign_sample_cpu_s",
                label,
                "s",
                [r["cpu_time_s"] for r in rows],
                command=cmd,
                load=load,
                extra={"wall_time": {"median": float(np.median([r["wall_time_s"] for r in rows]))}},
                notes=f"CPU time of one sample in its worker process (row cpu_time_s; wall median in extra); "
                f"statuses {sorted({r['status'] for r in rows})}",
            )
        )
    path = write_raw("campaign", {"machine": machine(), "figures": figures}, args.out)
    print(
        f"1 worker: {best1:.2f} s, 2 workers: {best2:.2f} s for {args.samples} samples -> speed-up {speedup:.2f}; "
        f"{max(per_worker_1):.3f} samples/s/worker (1), {max(per_worker_2):.3f} (2); {path}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
