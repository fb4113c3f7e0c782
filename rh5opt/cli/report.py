"""``rh5opt report``: rebuild a result folder's analysis, figures and 1 kHz file."""

from __future__ import annotations

import argparse

from rh5opt.cli.registry import subcommand


def _add_report_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("directory", help="a result directory holding solution.npz")
    parser.add_argument("--no-figures", action="store_true", help="skip the figures")


@subcommand("report", "rebuild analysis.json, figures and the 1 kHz trajectory from solution.npz",
            _add_report_arguments)
def run_report(args: argparse.Namespace) -> int:
    from rh5opt.report import report

    summary = report(args.directory, figures=not args.no_figures)
    print(f"{summary['case']}: {summary['classification']}, max CoP outside "
          f"{summary['max_cop_outside_m'] * 1000:.2f} mm; wrote {len(summary['files'])} files "
          f"in {args.directory}")
    from rh5opt.analysis.tracking import describe_tracking

    print("\n".join(describe_tracking(summary["tracking"])))
    return 0
