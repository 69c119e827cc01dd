#!/usr/bin/env python3
"""Every pair of a rendered home's panoramas that sees a shared surface,
with its baseline: the wide-baseline benchmark's pairs.

    wide_pairs.py RAW OUT [--min-share 0.05] [--stride 8]

RAW is a folder written by tools/blender/make_scene.py (its depth/*.npy and
gt.json, in the level frame; a tilt added later does not move the
centres). A pair counts when each panorama sees at least --min-share of its
own valid pixels (sampled every --stride) unoccluded in the other. OUT gets
wide_pairs.txt (nameA nameB per line, the format `im360-gpu match --pairs`
reads) and wide_pairs.json (each pair's baseline and both shares).
"""
import argparse
import json
import os

import numpy as np


def bearings(w, h, stride):
    theta = 2 * np.pi * (np.arange(0, w, stride) + 0.5) / w - np.pi
    phi = np.pi * (np.arange(0, h, stride) + 0.5) / h - np.pi / 2
    th, ph = np.meshgrid(theta, phi)
    return np.stack([np.sin(th) * np.cos(ph), np.sin(ph), np.cos(th) * np.cos(ph)], -1).reshape(-1, 3)


def share_seen(a, b, depth_b, points_a):
    """Share of a's sampled surface points that b sees unoccluded."""
    h, w = depth_b.shape
    x = points_a @ np.asarray(b["R"]).T + np.asarray(b["t"])
    n = np.linalg.norm(x, axis=1)
    theta = np.arctan2(x[:, 0], x[:, 2])
    phi = np.arcsin(np.clip(x[:, 1] / np.maximum(n, 1e-9), -1, 1))
    c = np.clip(((theta + np.pi) * w / (2 * np.pi)).astype(int), 0, w - 1)
    r = np.clip(((phi + np.pi / 2) * h / np.pi).astype(int), 0, h - 1)
    seen = depth_b[r, c]
    return float(np.mean(np.abs(n - seen) < 0.03 * seen + 0.03)) if len(n) else 0.0


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("raw")
    ap.add_argument("out")
    ap.add_argument("--min-share", type=float, default=0.05)
    ap.add_argument("--stride", type=int, default=8)
    args = ap.parse_args()
    gt = json.load(open(os.path.join(args.raw, "gt.json")))
    views = gt["images"]
    depth, points = [], []
    for v in views:
        d = np.load(os.path.join(args.raw, "depth", os.path.splitext(v["name"])[0] + ".npy")).astype(np.float64)
        h, w = d.shape
        u = bearings(w, h, args.stride)
        s = d[:: args.stride, :: args.stride].reshape(-1)  # the pixels of bearings()
        ok = np.isfinite(s) & (s > 0.05) & (s < 1e3)
        # World points: X = R^T (d u - t).
        x_cam = u[ok] * s[ok, None]
        points.append((x_cam - np.asarray(v["t"])) @ np.asarray(v["R"]))
        depth.append(d)
    rows = []
    for i in range(len(views)):
        for j in range(i + 1, len(views)):
            ab = share_seen(views[i], views[j], depth[j], points[i])
            ba = share_seen(views[j], views[i], depth[i], points[j])
            if min(ab, ba) < args.min_share:
                continue
            base = float(np.linalg.norm(np.subtract(views[i]["center"], views[j]["center"])))
            same = views[i].get("room") == views[j].get("room")
            rows.append({"a": views[i]["name"], "b": views[j]["name"], "baseline_m": base, "share_ab": ab, "share_ba": ba, "same_room": same})
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "wide_pairs.txt"), "w") as f:
        f.writelines(f"{r['a']} {r['b']}\n" for r in rows)
    with open(os.path.join(args.out, "wide_pairs.json"), "w") as f:
        json.dump({"min_share": args.min_share, "stride": args.stride, "pairs": rows}, f, indent=1)
    print(f"{len(rows)} covisible pairs of {len(views) * (len(views) - 1) // 2}")


if __name__ == "__main__":
    main()
