#!/usr/bin/env python3
"""Free-space conflicts of an sfm model: how often one panorama's points lie
where another panorama sees through to a farther surface.

    free_space.py SFM_DIR GT_JSON [--split ROOM] [--true-poses]

A point that camera c did not observe, but that falls in a direction where
c's own points lie, is in c's free space when it is nearer than 0.6 of their
median distance: c looks through the place where the model put it. A
model whose parts are laid over each other in the wrong place (a folded
corridor, a room placed on top of another) puts many points there.

Cameras are grouped by their `room` in gt.json; --split ROOM cuts that room
in two halves along its longest axis (true camera centres). The table gives,
for each pair of groups, the share of the second group's points projected
into the first group's covered directions that are in its free space (only
pairs of groups with a share of 20% or more, over 500 points or more; then
the totals within groups and between them). Only points whose rays meet at
--min-parallax degrees or more count, as tested points and as a camera's
own: a point seen along nearly parallel rays has no depth to speak of.

--true-poses scores the same tracks triangulated with the true poses
instead (observations more than 1 degree off are dropped), which is the
figure the layout would give if it were right.
"""
import argparse
import collections
import json
import math

import numpy as np

BINS = (48, 24)  # longitude x latitude: 7.5-degree cells
NEARER = 0.6  # a point nearer than this share of the cell's own median is in free space
MIN_OWN = 3  # own points a cell needs before it counts as seen
SHOWN = (0.2, 500)  # rows printed: at least this share, of at least this many points


def quat_to_matrix(qw, qx, qy, qz):
    return np.array([
        [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)],
        [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)],
        [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)],
    ])


def bearing(x, y, width, height):
    """Our ERP convention (src/scene/camera/erp.rs), COLMAP's EQUIRECTANGULAR."""
    theta = 2 * math.pi * x / width - math.pi
    phi = math.pi * y / height - math.pi / 2
    return np.array([math.sin(theta) * math.cos(phi), math.sin(phi), math.cos(theta) * math.cos(phi)])


def read_model(sfm):
    width, height = next(map(int, l.split()[2:4]) for l in open(f"{sfm}/cameras.txt") if not l.startswith("#"))
    cams, obs = {}, collections.defaultdict(list)
    head = None  # an image line waiting for its POINTS2D line (which may be empty)
    for line in open(f"{sfm}/images.txt"):
        if line.startswith("#") or (head is None and not line.strip()):
            continue
        if head is None:
            head = line.split()
            continue
        iid = int(head[0])
        cams[iid] = (" ".join(head[9:]), quat_to_matrix(*map(float, head[1:5])), np.array(list(map(float, head[5:8]))))
        q = line.split()
        for k in range(0, len(q) - 2, 3):
            if int(q[k + 2]) >= 0:
                obs[int(q[k + 2])].append((iid, bearing(float(q[k]), float(q[k + 1]), width, height)))
        head = None
    pts = []
    for l in open(f"{sfm}/points3D.txt"):
        if not l.startswith("#") and l.strip():
            p = l.split()
            pts.append((np.array(list(map(float, p[1:4]))), set(int(x) for x in p[8::2])))
    return cams, obs, pts


def triangulate(cams, obs):
    """Each track's least-squares ray intersection; observations over 1 degree off are dropped."""
    pts = []
    for ob in obs.values():
        a, b = np.zeros((3, 3)), np.zeros(3)
        for iid, u in ob:
            _, r, t = cams[iid]
            d = r.T @ u
            m = np.eye(3) - np.outer(d, d)
            a += m
            b += m @ (-r.T @ t)
        if np.linalg.cond(a) > 1e6:
            continue
        x = np.linalg.solve(a, b)
        keep = set()
        for iid, u in ob:
            v = cams[iid][1] @ x + cams[iid][2]
            if np.dot(v / np.linalg.norm(v), u) > math.cos(math.radians(1.0)):
                keep.add(iid)
        if len(keep) >= 2:
            pts.append((x, keep))
    return pts


def cells(dirs):
    lon = np.arctan2(dirs[:, 0], dirs[:, 2])
    lat = np.arcsin(np.clip(dirs[:, 1], -1, 1))
    i = ((lon + math.pi) / (2 * math.pi) * BINS[0]).astype(int) % BINS[0]
    j = np.clip(((lat + math.pi / 2) / math.pi * BINS[1]).astype(int), 0, BINS[1] - 1)
    return i * BINS[1] + j


def parallax_deg(cams, x, track):
    dirs = [x + cams[i][1].T @ cams[i][2] for i in track]  # x - centre
    dirs = [d / np.linalg.norm(d) for d in dirs]
    return max(math.degrees(math.acos(np.clip(np.dot(a, b), -1, 1))) for a in dirs for b in dirs)


def conflicts(cams, pts):
    """(camera name, other camera name) -> (points in free space, points tested)."""
    xs = np.array([p[0] for p in pts])
    tracks = [p[1] for p in pts]
    out = collections.defaultdict(lambda: [0, 0])
    for c, (name, r, t) in cams.items():
        xc = xs @ r.T + t
        dist = np.linalg.norm(xc, axis=1)
        cell = cells(xc / dist[:, None])
        own = np.array([c in tr for tr in tracks])
        median = {}
        for k in np.unique(cell[own]):
            d = dist[own & (cell == k)]
            if len(d) >= MIN_OWN:
                median[k] = np.median(d)
        for q in np.nonzero(~own)[0]:
            m = median.get(cell[q])
            if m is None:
                continue
            for o in tracks[q]:
                tally = out[(name, cams[o][0])]
                tally[0] += int(dist[q] < NEARER * m)
                tally[1] += 1
    return out


def groups(gt, split):
    room = {g["name"]: g.get("room", "?") for g in gt}
    centre = {g["name"]: -np.array(g["R"]).T @ np.array(g["t"]) for g in gt}
    group = dict(room)
    if split:
        names = [n for n in room if room[n] == split]
        if not names:
            raise SystemExit(f"--split {split}: no panorama of gt.json is in that room")
        axis = int(np.argmax(np.ptp(np.array([centre[n] for n in names]), axis=0)))
        mid = np.median([centre[n][axis] for n in names])
        for n in names:
            group[n] = f"{split}-{'a' if centre[n][axis] < mid else 'b'}"
    return group


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("sfm", help="an sfm folder (cameras.txt, images.txt, points3D.txt)")
    ap.add_argument("gt", help="the capture's gt.json")
    ap.add_argument("--split", help="a room of gt.json to cut in two halves")
    ap.add_argument("--true-poses", action="store_true", help="triangulate the tracks with the true poses")
    ap.add_argument("--min-parallax", type=float, default=5.0, help="degrees (default 5)")
    a = ap.parse_args()
    gt = json.load(open(a.gt))["images"]
    truth = {g["name"]: g for g in gt}
    cams, obs, pts = read_model(a.sfm)
    unknown = sorted(n for n, _, _ in cams.values() if n not in truth)
    if unknown:
        raise SystemExit(f"{a.sfm}: {len(unknown)} images are not in {a.gt} ({', '.join(unknown[:3])}...): another capture's gt.json?")
    if a.true_poses:
        cams = {i: (n, np.array(truth[n]["R"]), np.array(truth[n]["t"])) for i, (n, _, _) in cams.items()}
        pts = triangulate(cams, obs)
    pts = [p for p in pts if parallax_deg(cams, p[0], p[1]) >= a.min_parallax]
    group = groups(gt, a.split)
    table = collections.defaultdict(lambda: [0, 0])
    for (c, o), (hit, tested) in conflicts(cams, pts).items():
        cell = table[(group[c], group[o])]
        cell[0] += hit
        cell[1] += tested
    print(f"{len(pts)} points, {len(cams)} cameras ({'true poses' if a.true_poses else 'the model'})")
    print("| camera's group | points' group | in free space | tested | share |")
    print("| --- | --- | --- | --- | --- |")
    totals = {"within groups": [0, 0], "between groups": [0, 0]}
    for (g, h), (hit, tested) in sorted(table.items()):
        total = totals["within groups" if g == h else "between groups"]
        total[0] += hit
        total[1] += tested
        if tested >= SHOWN[1] and hit >= SHOWN[0] * tested:
            print(f"| {g} | {h} | {hit} | {tested} | {100 * hit / tested:.1f}% |")
    for name, (hit, tested) in totals.items():
        print(f"| {name} | | {hit} | {tested} | {100 * hit / max(tested, 1):.1f}% |")


if __name__ == "__main__":
    main()
