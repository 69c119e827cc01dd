#!/usr/bin/env python3
"""Depth priors against a capture's true mesh, for captures without true
depth maps (the photoreal homes keep only `mesh_gt.ply`).

    prior_accuracy.py CAPTURE PRIORS_DIR [--stereo STEREO_ONLY_PRIORS_DIR]

Each prior pixel's depth (`PRIORS_DIR/depth/<stem>.exr`, channel Z, along
the bearing) is compared with the distance along the same bearing to the
first hit on `CAPTURE/mesh_gt.ply`, from the true pose in `gt.json`. So the
priors must have been made with the true poses (`priors OUT --gt`).

Printed per view and over all views: the median absolute error, the share
more than 10 cm off, and how many of those lie beyond the true surface
(farther) or in front of it (nearer).

With --stereo, the pixels that PRIORS_DIR has and STEREO_ONLY_PRIORS_DIR
lacks are the plane fills; they are scored apart, by the fill's normal:
horizontal (floors, ceilings), vertical (walls) or tilted.

Needs numpy, trimesh and OpenEXR (pip install numpy trimesh OpenEXR).
"""
import argparse
import json
import os

import numpy as np
import OpenEXR
import trimesh


def exr(path, channel):
    return OpenEXR.File(path).channels()[channel].pixels.astype(np.float64)


def bearings(w, h):
    c, r = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    th = 2 * np.pi * c / w - np.pi
    ph = np.pi * r / h - np.pi / 2
    return np.stack([np.sin(th) * np.cos(ph), np.sin(ph), np.cos(th) * np.cos(ph)], -1).reshape(-1, 3)


def summary(e):
    a = np.abs(e)
    return (f"median |e| {np.median(a) * 100:.1f} cm, more than 10 cm off {np.mean(a > 0.1) * 100:.1f}% "
            f"(farther {np.mean(e > 0.1) * 100:.1f}%, nearer {np.mean(e < -0.1) * 100:.1f}%)")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("capture")
    ap.add_argument("priors")
    ap.add_argument("--stereo")
    a = ap.parse_args()
    gt = json.load(open(os.path.join(a.capture, "gt.json")))
    mesh = trimesh.load(os.path.join(a.capture, "mesh_gt.ply"), process=False)
    up = np.array([0.0, 0.0, 1.0])  # mesh_gt.ply is z-up
    caster = trimesh.ray.ray_triangle.RayMeshIntersector(mesh)
    errors, fills = [], {"horizontal": [], "vertical": [], "tilted": []}
    for im in gt["images"]:
        stem = os.path.splitext(im["name"])[0]
        path = os.path.join(a.priors, "depth", stem + ".exr")
        if not os.path.exists(path):
            continue
        d = exr(path, "Z")
        h, w = d.shape
        d = d.reshape(-1)
        r = np.array(im["R"])
        centre = -r.T @ np.array(im["t"])
        dirs = bearings(w, h) @ r
        idx = np.nonzero(np.isfinite(d) & (d > 0))[0]
        loc, ray, _ = caster.intersects_location(np.repeat(centre[None], len(idx), 0), dirs[idx], multiple_hits=False)
        true = np.full(len(idx), np.inf)
        true[ray] = np.linalg.norm(loc - centre, axis=1)
        e = d[idx] - true
        keep = np.isfinite(e)
        errors.append(e[keep])
        print(f"{im['name']}: {len(idx) / len(d) * 100:.0f}% with a prior; {summary(e[keep])}")
        if a.stereo:
            stereo = exr(os.path.join(a.stereo, "depth", stem + ".exr"), "Z").reshape(-1)
            normals = OpenEXR.File(os.path.join(a.priors, "normals", stem + ".exr")).channels()["RGB"].pixels.reshape(-1, 3)
            fill = ~(stereo[idx] > 0) & keep
            nz = np.abs(normals[idx] @ up)
            for kind, m in (("horizontal", nz > 0.9), ("vertical", nz < 0.1), ("tilted", (nz >= 0.1) & (nz <= 0.9))):
                fills[kind].append(e[fill & m])
    if not errors:
        raise SystemExit(f"{a.priors}/depth holds no <stem>.exr for any image of {a.capture}/gt.json: "
                         "pass the priors folder of a run on this capture (priors OUT --gt writes OUT/priors)")
    print(f"all views: {summary(np.concatenate(errors))}")
    for kind, v in fills.items():
        v = np.concatenate(v) if v else np.array([])
        if len(v):
            print(f"{kind} plane fills, {len(v)} pixels: {summary(v)}")


if __name__ == "__main__":
    main()
