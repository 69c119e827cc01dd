#!/usr/bin/env python3
"""Turn a rendered home (tools/blender's output) into a capture that looks
like a photographed one: per-panorama exposure and white balance, a tripod
(masked) and the operator's shadow at the bottom, a camera levelled only to
within 1 to 2 degrees, sensor noise, and JPEG at quality 85.

    capture_effects.py RAW OUT --seed N [--quality 85] [--tilt 1 2]

RAW is a folder written by make_scene.py (images/, depth/, gt.json,
pairs.txt, mesh_gt.ply). OUT gets images/, masks/, gt.json (the tilt folded
into each pose: R' = Q R, t' = Q t), pairs.txt, mesh_gt.ply and
effects.json (what was applied to each panorama). The same RAW and seed
give the same OUT, byte for byte.
"""
import argparse
import json
import math
import os
import shutil
import sys

import numpy as np
from PIL import Image


def srgb_to_linear(x):
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(x):
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def bearings(w, h):
    """Unit rays of every pixel centre, the project's ERP model (DESIGN.md)."""
    theta = 2 * np.pi * (np.arange(w) + 0.5) / w - np.pi
    phi = np.pi * (np.arange(h) + 0.5) / h - np.pi / 2
    th, ph = np.meshgrid(theta, phi)
    return np.stack([np.sin(th) * np.cos(ph), np.sin(ph), np.cos(th) * np.cos(ph)], -1)


def to_pixels(d, w, h):
    """Continuous (column, row) of unit rays d (..., 3)."""
    theta = np.arctan2(d[..., 0], d[..., 2])
    phi = np.arcsin(np.clip(d[..., 1], -1, 1))
    return (theta + np.pi) * w / (2 * np.pi) - 0.5, (phi + np.pi / 2) * h / np.pi - 0.5


def bilinear(img, c, r):
    """Sample img (h, w, k) at continuous pixels, wrapping across the seam."""
    h, w = img.shape[:2]
    r = np.clip(r, 0, h - 1)
    c0 = np.floor(c).astype(np.int64)
    r0 = np.minimum(np.floor(r).astype(np.int64), h - 2)
    fc = (c - c0)[..., None]
    fr = (r - r0)[..., None]
    c0 %= w
    c1 = (c0 + 1) % w
    top = img[r0, c0] * (1 - fc) + img[r0, c1] * fc
    bot = img[r0 + 1, c0] * (1 - fc) + img[r0 + 1, c1] * fc
    return top * (1 - fr) + bot * fr


def rotation(axis, deg):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    t = math.radians(deg)
    return np.eye(3) + math.sin(t) * k + (1 - math.cos(t)) * k @ k


def segment_distance(u, p0, p1):
    """Distance from the rays u (n, 3) through the origin to the segment
    p0-p1, and the ray parameter of the closest approach."""
    d = p1 - p0
    dd = d @ d
    ud = u @ d
    up0 = u @ p0
    dp0 = d @ p0
    den = np.maximum(dd - ud * ud, 1e-12)
    s = np.clip((up0 * ud - dp0) / den, 0.0, 1.0)  # along the segment
    q = p0[None, :] + s[:, None] * d[None, :]
    tray = np.sum(u * q, 1)
    return np.linalg.norm(q - np.maximum(tray, 0)[:, None] * u, axis=1), tray


def tripod(u, height, rng):
    """Pixels (of the level camera's rays u, (n, 3), y down) that hit a
    tripod standing under the camera: a hub below the lens and three legs
    to the floor. Returns the hit mask and a shade factor per ray."""
    hit = np.zeros(len(u), bool)
    shade = np.ones(len(u))
    # The hub: the mount and the head just below the lens.
    hub = u[:, 1] > math.cos(math.radians(rng.uniform(9, 13)))
    hit |= hub
    shade[hub] = 0.6 + 0.4 * (1 - u[hub, 1]) * 10
    spread = rng.uniform(0.35, 0.55)
    a0 = rng.uniform(0, 2 * math.pi)
    top = np.array([0.0, 0.35, 0.0])
    for k in range(3):
        a = a0 + 2 * math.pi * k / 3
        foot = np.array([spread * math.sin(a), height, spread * math.cos(a)])
        dist, tray = segment_distance(u, top, foot)
        leg = (tray > 0) & (dist < 0.012 + 0.006 * (1 - tray / np.linalg.norm(foot)))
        hit |= leg
        shade[leg] = 0.8 + 0.2 * math.cos(a - a0)
    return hit, shade


def operator_shadow(u, depth, height, rng):
    """A soft darkening where the floor lies in the operator's shadow: an
    ellipse on the floor a metre or two from the camera."""
    down = u[:, 1]
    t = height / np.maximum(down, 0.05)
    floor = (down > 0.05) & (np.abs(depth - t) < 0.03 * t + 0.02)
    px, pz = u[:, 0] * t, u[:, 2] * t
    b = rng.uniform(0, 2 * math.pi)
    dist = rng.uniform(1.0, 2.0)
    cx, cz = dist * math.sin(b), dist * math.cos(b)
    # The shadow's long axis points away from the camera (a light behind it).
    ax, az = math.sin(b), math.cos(b)
    along = (px - cx) * ax + (pz - cz) * az
    across = -(px - cx) * az + (pz - cz) * ax
    r = np.sqrt((along / 0.9) ** 2 + (across / 0.3) ** 2)
    alpha = np.where(floor, np.clip(1.4 - r, 0, 1), 0)
    return 1 - rng.uniform(0.25, 0.45) * alpha


def process(raw, name, pose, rng, args):
    rgb = np.asarray(Image.open(os.path.join(raw, "images", name)).convert("RGB"), np.float64) / 255
    h, w = rgb.shape[:2]
    lin = srgb_to_linear(rgb)
    stem = os.path.splitext(name)[0]
    depth = np.load(os.path.join(raw, "depth", stem + ".npy")).astype(np.float64)
    u = bearings(w, h).reshape(-1, 3)
    height = float(pose["center"][2])  # the floor is z = 0 in make_scene.py

    # Exposure and white balance differ from one panorama to the next.
    ev = rng.uniform(-0.6, 0.6)
    warm = rng.uniform(-0.10, 0.10)
    gains = np.array([math.exp(warm), 1.0, math.exp(-warm + rng.uniform(-0.03, 0.03))]) * 2**ev
    lin = lin * gains

    # The operator's shadow, then the tripod over it, in the level frame.
    lin = lin.reshape(-1, 3) * operator_shadow(u, depth.reshape(-1), height, rng)[:, None]
    hit, shade = tripod(u, height, rng)
    grey = rng.uniform(0.02, 0.05)
    lin[hit] = (grey * shade[hit])[:, None] * np.array([1.0, 1.0, 1.05])
    lin = lin.reshape(h, w, 3)
    mask = (~hit).reshape(h, w).astype(np.float64)

    # Levelled to within 1 to 2 degrees: the camera is turned by Q about a
    # horizontal axis; the new image at ray d' shows the old one at Q^T d'.
    tilt = rng.uniform(args.tilt[0], args.tilt[1])
    az = rng.uniform(0, 2 * math.pi)
    q = rotation([math.cos(az), 0.0, math.sin(az)], tilt)
    old = bearings(w, h) @ q  # rows: Q^T d'
    c, r = to_pixels(old, w, h)
    lin = bilinear(lin, c, r)
    mask = bilinear(mask[..., None], c, r)[..., 0]
    # Grow the tripod's mask by a pixel or two: the blur of its edge.
    whole = mask > 0.999
    keep = whole & np.roll(whole, 1, axis=1) & np.roll(whole, -1, axis=1)
    keep[1:] &= whole[:-1]
    keep[:-1] &= whole[1:]

    # Sensor noise: shot noise that grows with the signal, and read noise.
    sigma = np.sqrt(args.shot * np.maximum(lin, 0) + args.read**2)
    lin = lin + rng.standard_normal(lin.shape) * sigma

    out = np.round(linear_to_srgb(lin) * 255).astype(np.uint8)
    Image.fromarray(out).save(os.path.join(args.out, "images", name), quality=args.quality)
    Image.fromarray((keep * 255).astype(np.uint8)).save(os.path.join(args.out, "masks", stem + ".png"))

    R = q @ np.asarray(pose["R"], float)
    t = q @ np.asarray(pose["t"], float)
    posed = dict(pose, R=R.tolist(), t=t.tolist())
    effect = {"name": name, "exposure_ev": ev, "gains_rgb": gains.tolist(), "tilt_deg": tilt, "tilt_axis_azimuth_deg": math.degrees(az), "masked_share": float(1 - keep.mean())}
    return posed, effect


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("raw")
    ap.add_argument("out")
    ap.add_argument("--seed", type=int, required=True)
    ap.add_argument("--quality", type=int, default=85)
    ap.add_argument("--tilt", type=float, nargs=2, default=(1.0, 2.0), metavar=("MIN", "MAX"), help="degrees")
    ap.add_argument("--shot", type=float, default=6e-4, help="shot-noise variance per unit of linear signal")
    ap.add_argument("--read", type=float, default=3e-3, help="read-noise sigma, linear")
    args = ap.parse_args()
    gt_path = os.path.join(args.raw, "gt.json")
    if not os.path.isfile(gt_path):
        sys.exit(f"{args.raw}: no gt.json; give a folder written by tools/blender/make_scene.py")
    gt = json.load(open(gt_path))
    os.makedirs(os.path.join(args.out, "images"), exist_ok=True)
    os.makedirs(os.path.join(args.out, "masks"), exist_ok=True)
    rng = np.random.default_rng(args.seed)
    images, effects = [], []
    for pose in gt["images"]:
        posed, effect = process(args.raw, pose["name"], pose, rng, args)
        images.append(posed)
        effects.append(effect)
        print(f"{pose['name']}: {effect['exposure_ev']:+.2f} EV, tilt {effect['tilt_deg']:.2f} deg", flush=True)
    gt["images"] = images
    gt.pop("test", None)  # the held-out views are not rendered with the effects
    with open(os.path.join(args.out, "gt.json"), "w") as f:
        json.dump(gt, f, indent=1)
    with open(os.path.join(args.out, "effects.json"), "w") as f:
        json.dump({"seed": args.seed, "quality": args.quality, "images": effects}, f, indent=1)
    for extra in ("pairs.txt", "mesh_gt.ply", "rooms.json"):
        if os.path.isfile(os.path.join(args.raw, extra)):
            shutil.copyfile(os.path.join(args.raw, extra), os.path.join(args.out, extra))


if __name__ == "__main__":
    main()
