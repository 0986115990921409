"""`cdpr gains` and `cdpr sweep`: effective closed-loop gains of the controllers and the eps x eps_bar sweep.

cdpr gains [--controller NAME] [--config control.yaml] [--scenario reference] [--no-check]
cdpr sweep [--scenario reference] [--management on|off] [--epsilons 1,0.5,...] [--out DIR]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _cmd_gains(args: argparse.Namespace) -> int:
    from cdpr_control.allocator import TensionAllocator
    from cdpr_control.controllers import CONTROLLER_NAMES, ControlConfigError, load_control_config, make_controller
    from cdpr_control.gains import analytic_gains, format_gains_table, numerical_gains, relative_difference
    from cdpr_control.trajectory import Trajectory
    from cdpr_model.scenario import load_scenario

    try:
        config = load_control_config(args.config)
        scenario = load_scenario(args.scenario)
        names = [args.controller] if args.controller else list(CONTROLLER_NAMES)
        worst = 0.0
        for name in names:
            controller = make_controller(name, scenario.robot, config, scenario.control_period)
            analytic = analytic_gains(controller, config)
            numerical = None
            if not args.no_check:
                numerical = numerical_gains(
                    controller,
                    TensionAllocator.for_robot(scenario.robot, config.allocator),
                    scenario.robot,
                    Trajectory.from_scenario(scenario),
                )
                worst = max(
                    worst,
                    float(relative_difference(analytic.stiffness, numerical.stiffness).max()),
                    float(relative_difference(analytic.damping, numerical.damping).max()),
                )
            print(format_gains_table(name, analytic, numerical))
            if hasattr(controller, "equivalent_gains"):
                print(
                    format_gains_table(
                        f"{name} (continuous equivalent with the observer, L = "
                        f"{controller.observer.bandwidth:g} rad/s)",
                        controller.equivalent_gains(),
                    )
                )
            print()
    except (ControlConfigError, ValueError) as exc:
        print(f"cdpr gains: {exc}", file=sys.stderr)
        return 2
    if not args.no_check:
        print(f"largest relative difference analytic vs numerical (k, d): {worst:.2e}")
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    from ..evaluation.sweep import SWEEP_EPSILON_BARS, run_sweep, sweep_specs, write_sweep

    epsilons = [float(e) for e in args.epsilons.split(",")]
    bars = (
        SWEEP_EPSILON_BARS
        if args.epsilon_bars is None
        else [None if b.strip() == "none" else float(b) for b in args.epsilon_bars.split(",")]
    )

    def progress(row: dict) -> None:
        print(
            f"{row['controller']:<15} eps={row['epsilon']:<4g} eps_bar={row['epsilon_bar']!s:<5} "
            f"k={row['stiffness']:8.3f} max_err={row['max_position_error_mm']:8.3f} mm "
            f"force={row['peak_obstacle_force_n']:6.3f} N rate={row['rms_tension_rate_n_per_s']:7.3f} N/s",
            flush=True,
        )

    rows = run_sweep(args.scenario, args.management == "on", sweep_specs(epsilons, bars), progress=progress)
    data, figure = write_sweep(rows, Path(args.out))
    print(f"sweep: {data} {figure}")
    return 0


def add_control_parsers(sub) -> None:
    """Register `gains` and `sweep` on the cdpr subparsers."""
    from cdpr_control.controllers import CONTROLLER_NAMES

    gains = sub.add_parser("gains", help="effective closed-loop gains per axis (analytic, checked numerically)")
    gains.add_argument("--controller", choices=CONTROLLER_NAMES, help="one controller (default: all)")
    gains.add_argument("--config", default="", help="control YAML (default: the bundled control.yaml)")
    gains.add_argument("--scenario", default="reference", help="scenario whose start pose is the linearisation point")
    gains.add_argument("--no-check", action="store_true", help="skip the numerical linearisation")
    gains.set_defaults(func=_cmd_gains)
    sweep = sub.add_parser("sweep", help="eps x eps_bar sweep with matched PIDs (in-process) and its figure")
    sweep.add_argument("--scenario", default="reference")
    sweep.add_argument("--management", default="on", choices=["on", "off"])
    sweep.add_argument("--epsilons", default="1,0.5,0.3,0.2,0.1")
    sweep.add_argument("--epsilon-bars", help="comma list, 'none' = no ISS term (default none,1.7,0.5)")
    sweep.add_argument("--out", default="runs/sweep", help="directory for sweep.json and sweep.png")
    sweep.set_defaults(func=_cmd_sweep)
