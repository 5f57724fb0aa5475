#!/usr/bin/env python3
"""Summary table of the runs `run.sh` wrote: median (min–max) per build."""
import glob, json, os, re, statistics as st

out = os.environ.get("OUT", "/tmp/md")
rows = {}
for f in sorted(glob.glob(f"{out}/*-s*.json")):
    label, seed = re.match(r".*/(\w+)-s(\d+)\.json", f).groups()
    r = json.load(open(f))
    b = r["bus"]
    rows.setdefault(label, []).append(dict(
        done=str(r["done_reason"]), cov=r["coverage"] * 100, bpm=b["bytes_per_m2"] / 1000,
        coord=b["coordinator_bytes"] / 1e6, sim=b["sim_bytes"] / 1e6, agent=b["agent_bytes"] / 1e6,
        p50=b["decision_ms_p50"], p95=b["decision_ms_p95"], gaps=b.get("map_gaps", 0),
        wall=b.get("wall_s", 0)))


def med(v):
    return f"{st.median(v):.1f} ({min(v):.1f}–{max(v):.1f})"


print("| build | runs | ended | coverage % | bytes/m², kB | coordinator MB | robots (simulator) MB "
      "| agents MB | decision p50 ms | decision p95 ms | map gaps | wall s |")
print("|---|---|---|---|---|---|---|---|---|---|---|---|")
for label, rs in rows.items():
    ends = {}
    for x in rs:
        ends[x["done"]] = ends.get(x["done"], 0) + 1
    cols = [med([x[k] for x in rs]) for k in ("cov", "bpm", "coord", "sim", "agent", "p50", "p95")]
    print(f"| {label} | {len(rs)} | {', '.join(f'{k} {v}' for k, v in ends.items())} | "
          + " | ".join(cols) + f" | {sum(x['gaps'] for x in rs)} | {med([x['wall'] for x in rs])} |")
