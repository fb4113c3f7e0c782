"""``rh5opt list``: the shipped cases."""

from __future__ import annotations

import argparse

from rh5opt.cli.registry import subcommand


@subcommand("list", "list the shipped cases", lambda parser: None)
def run_list(args: argparse.Namespace) -> int:
    from rh5opt.case.schema import ALIASES, load_case, shipped_cases

    short = {v: k for k, v in ALIASES.items()}
    for name, path in shipped_cases().items():
        case = load_case(path)
        alias = f" ({short[name]})" if name in short else ""
        print(f"{name + alias:<28} {case.title}")
    return 0
