"""`station recipe check FILE`: validate a recipe and print its plan (station.recipes.check does the work)."""

from __future__ import annotations

import argparse
import sys

from station.cli.env import EXIT_USAGE


def add_parser(sub) -> None:
    rc = sub.add_parser("recipe", help="recipes")
    rs = rc.add_subparsers(dest="recipe_cmd", required=True)
    chk = rs.add_parser("check", help="validate a recipe and print its plan with the predicted duration")
    chk.add_argument("file")
    chk.add_argument("--json", action="store_true")
    chk.add_argument("--fixture-model", metavar="FILE", default=None,
                     help='predict a settle = "model" recipe with this fixture model\'s ring-down (JSON)')
    chk.set_defaults(func=recipe_check)


def recipe_check(args: argparse.Namespace) -> int:
    settle_for = None
    if args.fixture_model is not None:
        from station.fixture_use import from_file

        try:
            settle_for = from_file(args.fixture_model).fixture_model().settle_after
        except ValueError as exc:
            print(f"station: {exc}", file=sys.stderr)
            return EXIT_USAGE
    from station.recipes.check import check_command

    return int(check_command(args.file, args.json, settle_for))
