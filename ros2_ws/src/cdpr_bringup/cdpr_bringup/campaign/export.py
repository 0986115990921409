"""`cdpr campaign export DIR SAMPLE --out XDIR`: one sample as a `cdpr run` (every node a process).

Writes XDIR/scenario.yaml (the sample's scenario, redrawn from the campaign spec and the sample
id), XDIR/row.json (the sample's campaign row, when it is on disk) and an executable XDIR/run.sh
that runs the lockstep stack on it, writing XDIR/run/ (bag, metrics.json). The sample's sensing
(mode, fields, seed = the sample's seed) is the scenario's `sensing` section, and run.sh passes
`--sensing MODE` (with realistic sensing the orchestrator starts the state_estimator node). The plant
node's tension-rate limiter is switched off (plant:max_tension_rate=0.0): the campaign's in-process
loop applies the allocator's command as is, and with the limiter off the lockstep run equals it to 1e-9
(docs/DEVELOPING.md).
"""

from __future__ import annotations

import json
import math
import shlex
import stat
from pathlib import Path

import yaml

from .execute import SPEC_FILE
from .sampling import STATUS_OK, draw_sample
from .spec import CampaignSpecError, spec_from_dict
from .store import read_results, sample_path


def _json_value(value):
    return None if isinstance(value, float) and not math.isfinite(value) else value


def run_command(sample, scenario_file: str, run_dir: str) -> list[str]:
    """The `cdpr run` arguments (after the program) reproducing `sample`."""
    args = [
        "run",
        scenario_file,
        "--controller",
        sample.controller,
        "--management",
        "on" if sample.management else "off",
        "--mode",
        "lockstep",
        "--out",
        run_dir,
        "--quiet",
        "--param",
        "plant:max_tension_rate=0.0",
    ]
    return args + ["--sensing", sample.sensing_mode]  # the seed and fields: scenario.yaml's `sensing` section


def export_sample(campaign_dir: Path, sample_id: int, out: Path) -> Path:
    """Write scenario.yaml, row.json and run.sh for one sample; returns the run.sh path."""
    spec_file = Path(campaign_dir) / SPEC_FILE
    if not spec_file.is_file():
        raise CampaignSpecError(f"campaign directory {campaign_dir}: no {SPEC_FILE} (not a campaign directory)")
    spec = spec_from_dict(yaml.safe_load(spec_file.read_text()))
    if not 0 <= sample_id < spec.samples:
        raise CampaignSpecError(f"SAMPLE: {sample_id} is not a sample of {campaign_dir} (0..{spec.samples - 1})")
    sample = draw_sample(spec, sample_id)
    if sample.status != STATUS_OK:
        raise CampaignSpecError(f"sample {sample_id} was not run ({sample.status}: {sample.note}); nothing to export")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "scenario.yaml").write_text(
        f"# Sample {sample_id} of campaign '{spec.name}' (seed {spec.seed}); controller {sample.controller}, "
        f"management {'on' if sample.management else 'off'}, sensing {sample.sensing_mode}\n"
        + yaml.safe_dump(sample.scenario, sort_keys=False)
    )
    if sample_path(campaign_dir, sample_id).is_file():
        table = read_results(campaign_dir)
        row = next(r for r in table.to_pylist() if r["sample"] == sample_id)
        (out / "row.json").write_text(json.dumps({k: _json_value(v) for k, v in row.items()}, indent=1, sort_keys=True))
    args = " ".join(shlex.quote(a) for a in run_command(sample, "$here/scenario.yaml", "$here/run"))
    args = args.replace("'$here/scenario.yaml'", '"$here/scenario.yaml"').replace("'$here/run'", '"$here/run"')
    script = out / "run.sh"
    script.write_text(
        "#!/usr/bin/env bash\n"
        f"# Reproduces sample {sample_id} of campaign '{spec.name}' with every node as a process (lockstep).\n"
        "# Needs the stack's environment (. scripts/env.sh). Output: run/ (bag, metrics.json) next to this file.\n"
        "set -euo pipefail\n"
        'here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"\n'
        f'exec "${{PYTHON:-python3}}" -m cdpr_bringup {args} "$@"\n'
    )
    script.chmod(script.stat().st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)
    return script
