"""`cdpr campaign` verbs.

cdpr campaign SPEC.yaml --out DIR [--workers N | --scheduler ADDRESS] [--quiet]
cdpr campaign export DIR SAMPLE --out XDIR
cdpr campaign report DIR [--out RDIR]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

USAGE = __doc__.split("\n\n", 1)[1].rstrip()


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}")
    return value


def _run_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cdpr campaign", description="Run a robustness campaign on Dask distributed.")
    p.add_argument("spec", help="campaign YAML (e.g. campaigns/smoke.yaml)")
    p.add_argument("--out", required=True, help="campaign directory (rows/, results.parquet); rerun to resume")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--workers", type=_positive_int, help="LocalCluster worker processes (default: CPU count)")
    group.add_argument("--scheduler", help="address of a running Dask scheduler, e.g. tcp://10.0.0.5:8786")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    return p


def _export_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="cdpr campaign export",
        description="Scenario + run.sh reproducing one sample with every node as a process.",
    )
    p.add_argument("dir", help="campaign directory")
    p.add_argument("sample", type=int, help="sample id")
    p.add_argument("--out", required=True, help="export directory (scenario.yaml, run.sh, row.json)")
    return p


def _report_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="cdpr campaign report", description="Summary report (HTML + PNG + Markdown) of a campaign."
    )
    p.add_argument("dir", help="campaign directory")
    p.add_argument("--out", help="report directory (default DIR/report)")
    return p


def campaign_main(argv: list[str]) -> int:
    from cdpr_model.description import DescriptionError

    verb = argv[0] if argv else ""
    if verb in ("-h", "--help"):
        print(__doc__)
        for parser in (_run_parser(), _export_parser(), _report_parser()):
            print(parser.format_help())
        return 0
    try:
        if verb == "export":
            from .export import export_sample

            args = _export_parser().parse_args(argv[1:])
            run_sh = export_sample(Path(args.dir), args.sample, Path(args.out))
            print(f"exported sample {args.sample}: {run_sh}")
            return 0
        if verb == "report":
            from .report import build_campaign_report

            args = _report_parser().parse_args(argv[1:])
            html = build_campaign_report(Path(args.dir), Path(args.out) if args.out else None)
            print(f"report: {html}")
            return 0
        from .execute import run_campaign

        args = _run_parser().parse_args(argv)
        result = run_campaign(
            Path(args.spec), Path(args.out), workers=args.workers, scheduler=args.scheduler, progress=not args.quiet
        )
    except (DescriptionError, FileNotFoundError, ValueError) as exc:
        print(f"cdpr campaign: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # scheduler unreachable, etc.
        print(f"cdpr campaign: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    print(
        f"campaign {args.out}: {result.total} samples, {result.skipped} already done, {result.ran} run now "
        f"({result.failed} errors) in {result.seconds:.1f} s; results: {result.results}"
    )
    return 1 if result.failed else 0


def add_campaign_parser(sub) -> None:
    """Register `cdpr campaign` (its own argument parsing: SPEC | export | report)."""
    p = sub.add_parser(
        "campaign",
        help="robustness campaign on Dask (run | export | report)",
        usage=USAGE,
        description=USAGE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        add_help=False,
    )
    p.add_argument("-h", "--help", action="store_true", dest="campaign_help")
    p.add_argument("campaign_args", nargs=argparse.REMAINDER)
    p.set_defaults(func=lambda args: campaign_main(["--help"] if args.campaign_help else args.campaign_args))
