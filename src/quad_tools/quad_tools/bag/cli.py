"""``quad bag ...``: bag tools (``repair``)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from mcap.exceptions import McapError

from quad_tools.bag.reader import NotABagError
from quad_tools.bag.repair import repair

#: Exit code for a path that is not a bag, or a file that cannot be read.
BAD_INPUT = 2


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='quad bag', description='rosbag2 (MCAP) bag tools.')
    sub = parser.add_subparsers(dest='command', required=True)
    rep = sub.add_parser('repair', help='rebuild metadata.yaml from the MCAP file(s); complete '
                                        'a file cut short by a crash')
    rep.add_argument('bag', help='bag folder (holding <name>_0.mcap)')
    rep.add_argument('--no-backup', action='store_true',
                     help='do not keep a truncated original as <file>.truncated')
    return parser


def main_bag(argv: Sequence[str] | None = None) -> int:
    """Run ``quad bag <command> ...``; returns the exit code."""
    args = _parser().parse_args(argv)
    try:
        report = repair(args.bag, keep_truncated=not args.no_backup)
    except (NotABagError, McapError, OSError) as exc:
        print(f'quad bag repair: error: {exc}', file=sys.stderr)
        return BAD_INPUT
    print('\n'.join(report.lines()))
    return 0


if __name__ == '__main__':
    sys.exit(main_bag())
