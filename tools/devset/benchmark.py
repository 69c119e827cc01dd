#!/usr/bin/env python3
"""Score builds of im360-gpu on the development set: each home's sfm
(registered panoramas, pose AUC, seconds) and the wide-baseline benchmark
(every covisible pair matched alone, bucketed by baseline).

    benchmark.py DEVSET OUT --bin main=PATH --bin new=PATH [--only sfm|wide]
                 [--homes h1,h2] [--extra CAPTURE ...]

A --bin may carry flags for its sfm and match commands:
--bin "free=PATH --no-upright".

DEVSET is the folder tools/devset/build.sh writes (one capture per
sub-folder, each with gt.json, pairs.txt and wide_pairs.txt). --extra adds
captures outside it (for example a `scene --preset office` folder) to the
sfm scores. The builds run one after the other on the same inputs; OUT gets
each build's outputs and results.json, and the tables are printed as
markdown.
"""
import argparse
import json
import os
import shlex
import shutil
import subprocess
import sys
import time

# 3 to 6 overlaps its neighbours: it is the span the acceptance is stated on.
BUCKETS = [(0, 2), (2, 4), (4, 6), (3, 6), (6, 99)]


def fresh(out):
    """A folder left by another build would lend its caches and outputs."""
    if os.path.isdir(out):
        shutil.rmtree(out)


def run(cmd, log):
    t = time.time()
    with open(log, "w") as f:
        rc = subprocess.call(cmd, stdout=f, stderr=subprocess.STDOUT)
    return rc, time.time() - t


def sfm_scores(binary, flags, capture, out):
    fresh(out)
    rc, seconds = run([binary, "sfm", capture, "-o", out] + flags, out + ".log")
    row = {"capture": os.path.basename(capture.rstrip("/")), "rc": rc, "seconds": round(seconds, 1)}
    if rc != 0:
        return row
    scores = out + "_eval.json"
    if os.path.exists(scores):
        os.remove(scores)
    erc, _ = run([binary, "eval", "--gt", capture, "--model", os.path.join(out, "sfm"), "--json", scores], out + "_eval.log")
    if erc != 0:
        row.update(rc=f"eval {erc}")
        return row
    poses = json.load(open(scores))["poses"]
    report = json.load(open(os.path.join(out, "sfm_report.json")))
    row.update(registered=poses["registered"], total=poses["total"], models=report.get("models"), auc=poses["auc"], median_pair_error_deg=poses["median_pair_error_deg"])
    return row


def wide_scores(binary, flags, capture, out):
    pairs = os.path.join(capture, "wide_pairs.txt")
    if not os.path.isfile(pairs):
        pairs = os.path.join(capture, "pairs.txt")
    fresh(out)
    rc, seconds = run([binary, "match", capture, "--pairs", pairs, "-o", out] + flags, out + ".log")
    rows = []
    if rc == 0:
        for p in json.load(open(os.path.join(out, "match_report.json")))["gt"]["per_pair"]:
            rows.append({"a": p["a"], "b": p["b"], "baseline_m": p["baseline_m"], "verified": p["verified"], "pose_error_deg": p["pose_error_deg"]})
    return {"capture": os.path.basename(capture.rstrip("/")), "rc": rc, "seconds": round(seconds, 1), "pairs": rows}


def buckets(wide):
    """Share verified and share of those within 5 degrees, per baseline bucket.
    Captures whose baselines are not in metres (zind_pair) are left out, and
    so are failed runs (`markdown` names them)."""
    rows = [p for w in wide if w["capture"] != "zind_pair" and w["rc"] == 0 for p in w["pairs"]]
    out = []
    for lo, hi in BUCKETS:
        b = [p for p in rows if lo <= p["baseline_m"] < hi]
        v = [p for p in b if p["verified"]]
        ok = [p for p in v if p["pose_error_deg"] is not None and p["pose_error_deg"] <= 5]
        out.append({"bucket_m": [lo, hi], "pairs": len(b), "verified": len(v), "within_5deg": len(ok)})
    return out


def pct(a, b):
    return f"{100 * a / b:.0f}%" if b else "-"


def markdown(results):
    lines = ["| build | capture | registered | models | AUC@1/3/5/10 | sfm s |", "| --- | --- | --- | --- | --- | --- |"]
    for name, r in results.items():
        for s in r.get("sfm", []):
            if s["rc"] != 0:
                lines.append(f"| {name} | {s['capture']} | failed (rc {s['rc']}) | | | {s['seconds']} |")
                continue
            auc = " / ".join(f"{x:.1f}" for x in s["auc"])
            lines.append(f"| {name} | {s['capture']} | {s['registered']}/{s['total']} | {s['models']} | {auc} | {s['seconds']} |")
    lines += ["", "| build | baseline (m) | pairs | verified | within 5 deg of verified |", "| --- | --- | --- | --- | --- |"]
    for name, r in results.items():
        for b in r.get("buckets", []):
            lo, hi = b["bucket_m"]
            span = f"{lo} to {hi}" if hi < 99 else f"over {lo}"
            span += " (overlaps)" if (lo, hi) == (3, 6) else ""
            lines.append(f"| {name} | {span} | {b['pairs']} | {b['verified']} ({pct(b['verified'], b['pairs'])}) | {b['within_5deg']} ({pct(b['within_5deg'], b['verified'])}) |")
    for name, r in results.items():
        for w in r.get("wide", []):
            if w["rc"] != 0:
                lines.append(f"\n{name}: the wide-baseline match of {w['capture']} failed (rc {w['rc']}); it is left out of the buckets")
            elif w["capture"] == "zind_pair":
                for p in w["pairs"]:
                    lines.append(f"\n{name}: zind_pair verified {p['verified']}, pose error {p['pose_error_deg']} deg")
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("devset")
    ap.add_argument("out")
    ap.add_argument("--bin", action="append", required=True, metavar="NAME=PATH")
    ap.add_argument("--only", choices=["sfm", "wide"])
    ap.add_argument("--homes", default="")
    ap.add_argument("--extra", action="append", default=[])
    args = ap.parse_args()
    homes = sorted(d for d in os.listdir(args.devset) if os.path.isfile(os.path.join(args.devset, d, "gt.json")))
    if args.homes:
        homes = [h for h in homes if h in args.homes.split(",")]
    if not homes and not args.extra:
        sys.exit(f"{args.devset}: no capture folders (with gt.json); build the set with tools/devset/build.sh")
    captures = [os.path.join(args.devset, h) for h in homes]
    results = {}
    for spec in args.bin:
        name, _, command = spec.partition("=")
        binary, *flags = shlex.split(command)
        r = results.setdefault(name, {})
        root = os.path.join(args.out, name)
        os.makedirs(root, exist_ok=True)
        if args.only != "wide":
            r["sfm"] = [sfm_scores(binary, flags, c, os.path.join(root, os.path.basename(c.rstrip("/")) + "_sfm")) for c in captures + args.extra]
        if args.only != "sfm":
            r["wide"] = [wide_scores(binary, flags, c, os.path.join(root, os.path.basename(c) + "_wide")) for c in captures]
            r["buckets"] = buckets(r["wide"])
        r["command"] = command
        with open(os.path.join(args.out, "results.json"), "w") as f:
            json.dump(results, f, indent=1)
        print(markdown({name: r}), flush=True)
    print()
    print(markdown(results))


if __name__ == "__main__":
    main()
