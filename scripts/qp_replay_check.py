#!/usr/bin/env python3
"""Bit-identity check of cdpr_model.qp across code versions: record, then replay.

`record OUT`: run in-process closed loops (cdpr_bringup.evaluation.closed_loop.ClosedLoop; the
reference and push scenarios x every registered controller) and store every solve_box_qp call
(inputs, and x, y, z, z_box, status, iterations, polished of the result) plus a sha256 of each
loop's state/command/wrench/upper/applied series, as a pickle.
`replay IN [--loops]`: solve every recorded call again with the code of this checkout, forwards
and then backwards (so re-used solver objects see other histories), count the calls whose result
differs in any bit; with --loops also re-run the closed loops and compare their digests.

Typical use: `record` with the old code (another worktree's scripts/env.sh), `replay` with the new.
The pickle holds problem data only; load it only from a file you wrote yourself.
Usage: scripts/qp_replay_check.py record /tmp/qp_calls.pkl | replay /tmp/qp_calls.pkl [--loops]
"""

from __future__ import annotations

import argparse
import hashlib
import pickle
import sys
import time
from typing import Any

import numpy as np

from cdpr_model import qp as qp_module

SCENARIOS = ("reference", "push")
SERIES = ("state", "command", "wrench", "upper", "applied")


def result_key(result: Any) -> tuple:
    """The bits of a QPResult that must not change."""
    arrays = tuple(np.asarray(a).tobytes() for a in (result.x, result.y, result.z, result.z_box))
    return arrays + (result.status, result.iterations, result.polished)


def _copy(value: Any) -> Any:
    return np.array(value, copy=True) if isinstance(value, np.ndarray) else value


def loop_digests() -> dict[tuple[str, str], str]:
    """sha256 of the recorded series of every closed loop (imports after any patching of qp)."""
    from cdpr_bringup.evaluation.closed_loop import ClosedLoop
    from cdpr_control.controllers import CONTROLLER_NAMES
    from cdpr_model.scenario import load_scenario

    digests = {}
    for scenario in SCENARIOS:
        for controller in CONTROLLER_NAMES:
            start = time.perf_counter()
            record = ClosedLoop(load_scenario(scenario), controller=controller).run()
            digest = hashlib.sha256()
            for name in SERIES:
                digest.update(np.asarray(getattr(record, name)).tobytes())
            digests[(scenario, controller)] = digest.hexdigest()
            print(f"  {scenario} {controller}: {time.perf_counter() - start:.1f} s", flush=True)
    return digests


def record(path: str) -> None:
    calls: list = []
    real = qp_module.solve_box_qp

    def recording(*args: Any, **kwargs: Any) -> Any:
        inputs = ([_copy(a) for a in args], {k: _copy(v) for k, v in kwargs.items()})
        result = real(*args, **kwargs)
        calls.append((*inputs, result_key(result)))
        return result

    qp_module.solve_box_qp = recording  # before the callers import it (they bind the name)
    digests = loop_digests()
    with open(path, "wb") as out:
        pickle.dump({"calls": calls, "loops": digests}, out)
    print(f"recorded {len(calls)} calls of {len(digests)} closed loops to {path}")


def replay(path: str, loops: bool) -> int:
    with open(path, "rb") as src:
        data = pickle.load(src)  # (a file this script wrote)
    calls = data["calls"]
    mismatches = 0
    for order in (range(len(calls)), reversed(range(len(calls)))):
        for i in order:
            args, kwargs, expected = calls[i]
            if result_key(qp_module.solve_box_qp(*args, **kwargs)) != expected:
                mismatches += 1
    print(f"replayed {2 * len(calls)} calls: {mismatches} differ")
    different = 0
    if loops:
        for key, digest in loop_digests().items():
            same = data["loops"].get(key) == digest
            different += not same
            print(f"  {key[0]} {key[1]}: {'identical' if same else 'DIFFERENT'}")
    return 1 if mismatches or different else 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("mode", choices=("record", "replay"))
    parser.add_argument("path", help="pickle file of the recorded calls")
    parser.add_argument("--loops", action="store_true", help="replay: also re-run and compare the closed loops")
    args = parser.parse_args(argv)
    if args.mode == "record":
        record(args.path)
        return 0
    return replay(args.path, args.loops)


if __name__ == "__main__":
    sys.exit(main())
