#!/usr/bin/env python3
"""Prints how many non-static rows one entity has in a `.rrd` (rerun-sdk's reader).

usage: rrd_rows.py FILE.rrd ENTITY
"""
import sys

from rerun.experimental import RrdReader


def main() -> int:
    if len(sys.argv) != 3:
        print(__doc__.strip(), file=sys.stderr)
        return 2
    path, entity = sys.argv[1], sys.argv[2].lstrip("/")
    rows = sum(
        c.num_rows
        for c in RrdReader(path).stream()
        if c.entity_path.lstrip("/") == entity and not c.is_static
    )
    print(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
