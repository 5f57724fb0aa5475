#!/usr/bin/env python3
"""Reads a fleet `.rrd` back with rerun-sdk's reader and checks what a run must contain.

usage: check_rrd.py FILE.rrd --scans N --agents K

Checks that every entity fleet's view promises exists with its archetype, that the
per-scan entities have exactly one row per scan, that every robot has its pose, heading,
trail, path and target, that the timelines exist and that the blueprint is in the file.
Prints a JSON summary (entity -> archetypes, rows) on success; exits 1 with the reasons
otherwise.
"""
import argparse
import json
import sys

from rerun.experimental import RrdReader

EXPECTED = {
    "world/truth": "rerun.archetypes.LineStrips2D",
    "world/map/solid": "rerun.archetypes.LineStrips2D",
    "world/map/free": "rerun.archetypes.LineStrips2D",
    "world/scan/raw": "rerun.archetypes.Points2D",
    "world/scan/averaged": "rerun.archetypes.Points2D",
    "world/local_map/solid": "rerun.archetypes.LineStrips2D",
    "world/local_map/free": "rerun.archetypes.LineStrips2D",
    "world/nbv/candidates": "rerun.archetypes.Points2D",
    "world/nbv/reachable": "rerun.archetypes.LineStrips2D",
    "world/nbv/paths": "rerun.archetypes.LineStrips2D",
    "world/camera/markers": "rerun.archetypes.Points2D",
    "plots/coverage": "rerun.archetypes.Scalars",
    "plots/free_edge_m": "rerun.archetypes.Scalars",
    "plots/scans": "rerun.archetypes.Scalars",
    "plots/planning_ms": "rerun.archetypes.Scalars",
    "events": "rerun.archetypes.TextLog",
}
PER_ROBOT = {
    "pose": "rerun.archetypes.Points2D",
    "heading": "rerun.archetypes.Arrows2D",
    "trail": "rerun.archetypes.LineStrips2D",
    "path": "rerun.archetypes.LineStrips2D",
    "target": "rerun.archetypes.Points2D",
    "true_pose": "rerun.archetypes.Points2D",
}
# One row per merged scan.
PER_SCAN = ["world/scan/raw", "world/map/solid", "world/map/free", "plots/coverage", "plots/scans"]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("rrd")
    ap.add_argument("--scans", type=int, required=True)
    ap.add_argument("--agents", type=int, required=True)
    args = ap.parse_args()

    reader = RrdReader(args.rrd)
    problems = []
    if not reader.recordings():
        problems.append("no recording store")
    if not reader.blueprints():
        problems.append("no blueprint in the file")

    entities = {}
    timelines = set()
    for chunk in reader.stream():
        path = chunk.entity_path.lstrip("/")
        entry = entities.setdefault(path, {"archetypes": set(), "rows": 0, "static_rows": 0})
        for field in chunk.to_record_batch().schema:
            meta = field.metadata or {}
            arch = meta.get(b"rerun:archetype")
            if arch:
                entry["archetypes"].add(arch.decode())
        if chunk.is_static:
            entry["static_rows"] += chunk.num_rows
        else:
            entry["rows"] += chunk.num_rows
        timelines.update(chunk.timeline_names)

    expected = dict(EXPECTED)
    for robot in range(args.agents):
        for part, arch in PER_ROBOT.items():
            expected[f"world/robots/{robot}/{part}"] = arch
    for path, arch in expected.items():
        got = entities.get(path)
        if got is None:
            problems.append(f"missing entity {path}")
        elif arch not in got["archetypes"]:
            problems.append(f"{path}: archetype {arch} not in {sorted(got['archetypes'])}")
    if entities.get("world/truth", {}).get("static_rows", 0) != 1:
        problems.append("world/truth must be logged once, static")
    for path in PER_SCAN:
        rows = entities.get(path, {}).get("rows", 0)
        if rows != args.scans:
            problems.append(f"{path}: {rows} rows for {args.scans} scans")
    for tl in ["sim_time", "scan"]:
        if tl not in timelines:
            problems.append(f"timeline {tl} missing (have {sorted(timelines)})")

    if problems:
        for p in problems:
            print("check_rrd:", p, file=sys.stderr)
        return 1
    summary = {
        p: {"archetypes": sorted(e["archetypes"]), "rows": e["rows"], "static_rows": e["static_rows"]}
        for p, e in sorted(entities.items())
    }
    print(json.dumps({"entities": summary, "timelines": sorted(timelines)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
