#!/usr/bin/env python3
"""Realistic-sensing measurements in-process (the same functions as the lockstep ROS graph):
estimator error against the plant's truth, detection latency / identity / false alarms over
noise seeds, RES-ISS-CLF-QP tracking RMS from the truth, and the identifiability table.

Usage: python scripts/sensing_stats.py [--seeds 20] [--modes realistic realistic_tracker]
       [--scenarios reference withdraw free push] [--identifiability] [--json out.json]
Latency is measured from the geometric onset (first plant step at which the plant's wrap memory
holds cable 2 wrapped) to the detector's onset stamp; end-of-contact from the unwrap step.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np

from cdpr_bringup.evaluation.closed_loop import ClosedLoop
from cdpr_bringup.evaluation.sensed_loop import signature_config_for
from cdpr_collision.detector import KIND_CABLE
from cdpr_collision.signature import closest_signatures, encoder_signatures, tracker_whitening, wrench_separation
from cdpr_control.trajectory import Trajectory
from cdpr_model.scenario import load_scenario
from cdpr_sim.sensing import sensing_config_from_dict


def tracking_rms(rec: dict, trajectory: Trajectory) -> tuple[float, float]:
    """(position RMS [m], angle RMS [rad]) of the plant's TRUE pose against y_d at every plant step."""
    truth = rec["true_state"]
    ref = np.array([trajectory.sample(t)[0] for t in rec["time"]])
    dp = np.linalg.norm(truth[:, 0:3] - ref[:, 0:3], axis=1)
    da = np.linalg.norm(truth[:, 3:6] - ref[:, 3:6], axis=1)
    return float(np.sqrt(np.mean(dp**2))), float(np.sqrt(np.mean(da**2)))


def estimator_rms(rec: dict) -> tuple[float, float]:
    """(position RMS [m], angle RMS [rad]) of the published state against the truth."""
    e = rec["state"][:, 0:6] - rec["true_state"][:, 0:6]
    return float(np.sqrt(np.mean(np.sum(e[:, 0:3] ** 2, axis=1)))), float(
        np.sqrt(np.mean(np.sum(e[:, 3:6] ** 2, axis=1)))
    )


def detection_summary(rec: dict, cable: int = 2) -> dict:
    """Latency [s] of the first CABLE detection after the geometric onset of `cable`, the reported
    cables, and the end-of-contact delay [s] after the unwrap (nan when not applicable)."""
    t = rec["time"]
    wrapped = rec["wrapped"][:, cable - 1]
    flagged = (rec["collision_kind"] == KIND_CABLE) & rec["in_collision"]
    cables = sorted({int(c) for c in rec["collision_cable"][flagged]})
    out = {"cables_flagged": cables, "latency": math.nan, "end_delay": math.nan, "false_alarm": False}
    if wrapped.any():
        onset = t[np.argmax(wrapped)]
        hits = np.flatnonzero(flagged & (rec["collision_cable"] == cable) & (t >= onset - 1e-9))
        out["latency"] = float(t[hits[0]] - onset) if hits.size else math.nan
        out["false_alarm"] = bool(np.any(flagged & (t < onset - 1e-9)))
        unwrap = np.flatnonzero(wrapped[:-1] & ~wrapped[1:])
        if unwrap.size:
            t_unwrap = t[unwrap[-1] + 1]
            after = np.flatnonzero((t >= t_unwrap) & ~flagged)
            out["end_delay"] = float(t[after[0]] - t_unwrap) if after.size else math.nan
    else:
        out["false_alarm"] = bool(flagged.any())
    out["wrong_cable"] = any(c != cable for c in cables) if wrapped.any() else False
    return out


def run(scenario_name: str, mode: str, seed: int, controller: str = "res_iss_clf_qp") -> dict:
    scenario = load_scenario(scenario_name)
    sensing = sensing_config_from_dict({**scenario.sensing, "seed": seed}, mode=mode)
    rec = ClosedLoop(scenario, controller, sensing=sensing).run().arrays()
    traj = Trajectory.from_scenario(scenario)
    result = {"scenario": scenario_name, "mode": mode, "seed": seed, **detection_summary(rec)}
    result["tracking_rms_m"], result["tracking_rms_rad"] = tracking_rms(rec, traj)
    result["estimator_rms_m"], result["estimator_rms_rad"] = estimator_rms(rec)
    return result


def identifiability(times: np.ndarray, mode: str = "realistic_tracker") -> list[dict]:
    """Along the reference path (pose = y_d(t)): per cable, the largest cosine with another cable's
    signature, lengths only and with the tracker (defaults of `realistic`)."""
    scenario = load_scenario("reference")
    traj = Trajectory.from_scenario(scenario)
    robot = scenario.robot
    cfg = signature_config_for(sensing_config_from_dict({}, mode=mode))
    rows = []
    for t in times:
        pose = traj.sample(float(t))[0]
        enc, jac = encoder_signatures(robot, pose, cfg.length_noise_std)
        _, trk = tracker_whitening(jac, cfg.length_noise_std, cfg.tracker_position_std, cfg.tracker_angle_std)
        separation = np.degrees(wrench_separation(robot, pose))
        np.fill_diagonal(separation, np.inf)
        for i in range(robot.cable_count):
            j = int(np.argmin(separation[i]))
            rows.append(
                {
                    "time": float(t),
                    "sensors": "tensions(wrench)",
                    "cable": i + 1,
                    "sensitivity_per_mm": math.nan,
                    "closest": j + 1,
                    "cosine": float(math.cos(math.radians(separation[i, j]))),
                    "angle_deg": float(separation[i, j]),
                }
            )
        for name, sig in (("encoders", enc), ("encoders+tracker", np.vstack((enc, trk)))):
            norms, closest, cosine = closest_signatures(sig)
            for i in range(robot.cable_count):
                rows.append(
                    {
                        "time": float(t),
                        "sensors": name,
                        "cable": i + 1,
                        "sensitivity_per_mm": float(norms[i] * 1e-3),
                        "closest": int(closest[i]) + 1,
                        "cosine": float(cosine[i]),
                    }
                )
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--modes", nargs="+", default=["realistic", "realistic_tracker"])
    parser.add_argument("--scenarios", nargs="+", default=["reference", "withdraw", "free", "push"])
    parser.add_argument("--identifiability", action="store_true", help="print the identifiability table only")
    parser.add_argument("--json", help="write all results to this file")
    args = parser.parse_args(argv)
    if args.identifiability:
        rows = identifiability(np.array([1.0, 3.0, 4.56, 4.64, 6.0, 7.5, 9.0]))
        print("time_s sensors cable sensitivity[sigma/mm] closest cosine (tensions: smallest principal angle)")
        for r in rows:
            extra = f" angle {r['angle_deg']:.1f} deg" if "angle_deg" in r else ""
            print(
                f"{r['time']:.2f} {r['sensors']} {r['cable']} "
                f"{r['sensitivity_per_mm']:.2f} {r['closest']} {r['cosine']:+.4f}{extra}"
            )
        return 0
    results = []
    for mode in args.modes:
        for name in args.scenarios:
            runs = [run(name, mode, seed) for seed in range(args.seeds)]
            results.extend(runs)
            lat = np.array([r["latency"] for r in runs])
            end = np.array([r["end_delay"] for r in runs])
            fa = sum(r["false_alarm"] for r in runs)
            wrong = sum(r["wrong_cable"] for r in runs)
            missed = int(np.sum(np.isnan(lat))) if name in ("reference", "withdraw") else 0
            est_m = np.array([r["estimator_rms_m"] for r in runs])
            est_r = np.array([r["estimator_rms_rad"] for r in runs])
            trk = np.array([r["tracking_rms_m"] for r in runs])

            def mmm(a: np.ndarray, scale: float = 1.0) -> str:
                a = a[np.isfinite(a)] * scale
                return "n/a" if a.size == 0 else f"{a.min():.0f}/{np.median(a):.0f}/{a.max():.0f}"

            print(
                f"{mode:18s} {name:9s} latency ms min/med/max {mmm(lat, 1e3):>12s} missed {missed} "
                f"end ms {mmm(end, 1e3):>12s} wrong {wrong} false {fa} "
                f"est RMS {np.median(est_m) * 1e3:.3f} mm {math.degrees(np.median(est_r)):.4f} deg "
                f"track RMS {np.median(trk) * 1e3:.2f} mm",
                flush=True,
            )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
