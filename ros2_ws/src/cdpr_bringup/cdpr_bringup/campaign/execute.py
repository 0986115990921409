"""Run a campaign's samples on Dask distributed and store every finished row at once.

Execution: a LocalCluster of N single-threaded worker processes (default), or an existing
scheduler (``dask scheduler`` + ``dask worker``s started by hand, a dask-jobqueue SLURMCluster, ...)
at ADDRESS. Each sample is one task keyed ``<campaign>-sample-<id>`` (the function
:func:`cdpr_bringup.campaign.runner.evaluate_sample`, which depends only on the spec and the id);
the client writes each returned row atomically (store.write_row), so the workers need no shared
file system. A worker that dies takes its in-flight tasks with it; the scheduler reruns them on
another worker (Dask's allowed-failures, 3 by default) and since a row is keyed by its sample id,
a sample is written once. Rerunning the same command skips the samples already on disk.
"""

from __future__ import annotations

import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import yaml

from .runner import evaluate_sample
from .sampling import STATUS_ERROR
from .spec import CampaignSpec, CampaignSpecError, load_spec, spec_from_dict
from .store import consolidate, finished_samples, write_row

SPEC_FILE = "campaign.yaml"


@dataclass
class CampaignResult:
    total: int
    skipped: int  # already on disk (resume)
    ran: int  # finished in this call
    failed: int  # rows with status error written in this call
    seconds: float
    results: Path | None


def prepare_directory(spec_path: Path, out: Path) -> tuple[CampaignSpec, dict]:
    """Validate the spec, resolve its base scenario path and record it in DIR/campaign.yaml; a
    directory holding another campaign is refused (resume needs the same spec)."""
    spec = load_spec(spec_path)
    raw = dict(spec.raw)
    base = Path(spec.base_scenario)
    if not base.is_absolute() and (spec_path.parent / base).is_file():
        raw["base_scenario"] = str((spec_path.parent / base).resolve())
    elif base.is_file():
        raw["base_scenario"] = str(base.resolve())
    spec = spec_from_dict(raw)
    out.mkdir(parents=True, exist_ok=True)
    stored = out / SPEC_FILE
    if stored.is_file():
        previous = yaml.safe_load(stored.read_text())
        if previous != raw:
            raise CampaignSpecError(
                f"--out {out}: holds another campaign ({stored} differs from {spec_path}); "
                "use a new --out directory, or the same spec to resume"
            )
    else:
        stored.write_text(yaml.safe_dump(raw, sort_keys=True))
    return spec, raw


def _progress(done: int, total: int, failed: int, start: float, enabled: bool) -> None:
    if not enabled:
        return
    elapsed = time.monotonic() - start
    rate = done / elapsed if elapsed > 0 else 0.0
    eta = (total - done) / rate if rate > 0 else float("nan")
    eta_text = time.strftime("%H:%M:%S", time.gmtime(eta)) if math.isfinite(eta) else "--:--"
    print(
        f"\r  {done}/{total} samples  {failed} failed  {rate:5.2f} samples/s  elapsed {elapsed:6.1f} s  ETA {eta_text}",
        end="",
        file=sys.stderr,
        flush=True,
    )


def local_cluster(workers: int):
    """A Dask LocalCluster of `workers` single-threaded worker processes on 127.0.0.1 (any free
    scheduler port, dashboard on any free port, logs at ERROR and above)."""
    from distributed import LocalCluster

    return LocalCluster(
        n_workers=workers,
        threads_per_worker=1,
        processes=True,
        dashboard_address=":0",
        host="127.0.0.1",
        scheduler_port=0,
        silence_logs=40,
    )


def _client(workers: int | None, scheduler: str | None):
    from distributed import Client

    if scheduler:
        return Client(scheduler, timeout="60s"), None
    cluster = local_cluster(workers or os.cpu_count() or 1)
    return Client(cluster), cluster


def run_campaign(
    spec_path: Path,
    out: Path,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: bool = True,
    retries: int = 2,
) -> CampaignResult:
    """Run every sample of the spec not yet in `out` (see the module docstring)."""
    from distributed import as_completed

    spec, raw = prepare_directory(Path(spec_path), Path(out))
    done = finished_samples(out)
    todo = [i for i in range(spec.samples) if i not in done]
    start = time.monotonic()
    failed = ran = 0
    if todo:
        client, cluster = _client(workers, scheduler)
        try:
            futures = [
                client.submit(evaluate_sample, raw, i, key=f"{spec.name}-sample-{i:06d}", retries=retries, pure=False)
                for i in todo
            ]
            ids = {f.key: i for f, i in zip(futures, todo)}
            _progress(0, len(todo), 0, start, progress)
            for future in as_completed(futures):
                try:
                    row = future.result()
                except Exception as exc:  # noqa: BLE001 - KilledWorker after retries, etc.: an error row
                    row = {"sample": ids[future.key], "status": STATUS_ERROR, "note": f"{type(exc).__name__}: {exc}"}
                failed += row.get("status") == STATUS_ERROR
                write_row(out, row)
                ran += 1
                future.release()
                _progress(ran, len(todo), failed, start, progress)
        finally:
            if progress:
                print("", file=sys.stderr)
            client.close()
            if cluster is not None:
                cluster.close()
    results = consolidate(out) if (done or todo) else None
    return CampaignResult(spec.samples, len(done), ran, failed, time.monotonic() - start, results)
