#!/usr/bin/env python3
"""How level the match stage's levelling left a capture: for every pair of
panoramas, the relative tilt of the true relative rotation (the angle by
which it turns the vertical) before and after each panorama is turned by
its estimated down (`match_report.json`'s `levelling.down`), and after
each is turned by its vertical edges' down alone (`levelling.vertical`).

    tools/devset/levelling_error.py OUT/match_report.json CAPTURE/gt.json

The measure needs no world frame: a level pair's true relative rotation is
a pure turn about the vertical, whatever the world's axes.
"""
import itertools
import json
import sys

import numpy as np


def angle(a, b):
    return np.degrees(np.arccos(np.clip(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))


def level_from_camera(down):
    """The least turn that takes `down` to +y (as src/sfm/levelling.rs)."""
    axis = np.cross(down, [0, 1, 0])
    s = np.linalg.norm(axis)
    if s < 1e-12:
        return np.eye(3) if down[1] >= 0 else np.diag([1.0, -1.0, -1.0])
    axis /= s
    t = np.arctan2(s, down[1])
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(t) * k + (1 - np.cos(t)) * k @ k


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    report, gt = json.load(open(sys.argv[1])), json.load(open(sys.argv[2]))
    lev = report.get("levelling")
    if not lev:
        sys.exit(f"{sys.argv[1]}: no levelling (run without --no-level, --no-upright or --no-dense)")
    by_name = {g["name"]: np.array(g["R"]) for g in gt["images"]}
    images = [i for i in lev["images"] if i["name"] in by_name]
    turns = [level_from_camera(np.array(i["down"])) for i in images]
    rot = [by_name[i["name"]] for i in images]
    # Each panorama turned by its own vertical edges' down alone (level without one).
    edges = [level_from_camera(np.array(i["vertical"]["down"])) if i.get("vertical") else np.eye(3) for i in images]
    before, after, alone = [], [], []
    for a, b in itertools.combinations(range(len(rot)), 2):
        truth = rot[b] @ rot[a].T
        before.append(angle(truth @ [0, 1, 0], [0, 1, 0]))
        after.append(angle(turns[b] @ truth @ turns[a].T @ [0, 1, 0], [0, 1, 0]))
        alone.append(angle(edges[b] @ truth @ edges[a].T @ [0, 1, 0], [0, 1, 0]))
    print(
        f"{len(before)} pairs of panoramas; levelled from {lev['pairs']} pairs, {lev['pairs_levelled']} kept their levelled matching; "
        f"relative tilt median {np.median(before):.2f} (max {np.max(before):.2f}) -> {np.median(after):.2f} (max {np.max(after):.2f}) degrees"
    )
    if any(i.get("vertical") for i in images):
        print(f"turned by each panorama's vertical edges alone: {np.median(alone):.2f} (max {np.max(alone):.2f}) degrees")


if __name__ == "__main__":
    main()
