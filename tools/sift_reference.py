#!/usr/bin/env python3
"""OpenCV SIFT on the cube faces of a capture's pairs, scored against gt.json.

A peer baseline for `im360-gpu match`: the same protocol (features on six
90-degree cube faces of each ERP panorama, ratio test 0.8, a match is
consistent when its angular epipolar error under the true relative pose is
below 0.5 degrees), with OpenCV's SIFT instead of ours.

    pip install opencv-python-headless numpy
    python3 tools/sift_reference.py CAPTURE [--face 0] [--mutual]

Conventions are DESIGN.md's: theta = 2 pi x / W - pi, phi = pi y / H - pi/2,
bearing (sin t cos p, sin p, cos t cos p), y down; gt.json holds
cam_from_world R (rows) and t.
"""
import argparse, json, math, os, sys
import numpy as np
import cv2

def faces(size):
    """(forward, right, down) axes of the six faces +X, -X, +Y, -Y, +Z, -Z (y down)."""
    out = []
    for fw in [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)]:
        fw = np.array(fw, float)
        down = np.array([0, 1.0, 0]) if abs(fw[1]) < 0.5 else np.array([0, 0, -fw[1]])
        right = np.cross(down, fw)
        out.append((fw, right, down))
    return out

def face_bearings(size, axes):
    fw, right, down = axes
    c = (np.arange(size) + 0.5) / size * 2 - 1
    xx, yy = np.meshgrid(c, c)
    d = fw[None, None, :] + xx[..., None] * right + yy[..., None] * down
    return d / np.linalg.norm(d, axis=-1, keepdims=True)

def to_erp(d, w, h):
    th = np.arctan2(d[..., 0], d[..., 2]); ph = np.arctan2(d[..., 1], np.hypot(d[..., 0], d[..., 2]))
    return (th + math.pi) * w / (2 * math.pi), (ph + math.pi / 2) * h / math.pi

def features(path, size, mask_path):
    img = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
    mask = cv2.imread(mask_path, cv2.IMREAD_GRAYSCALE) if mask_path and os.path.exists(mask_path) else None
    h, w = img.shape
    size = size or int(w / math.pi)
    sift = cv2.SIFT_create()
    bearings, descs = [], []
    for axes in faces(size):
        d = face_bearings(size, axes)
        x, y = to_erp(d, w, h)
        mx, my = (x - 0.5).astype(np.float32), (y - 0.5).astype(np.float32)
        face = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        fm = None
        if mask is not None:
            fm = (cv2.remap(mask, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_WRAP) > 127).astype(np.uint8)
        kps, des = sift.detectAndCompute(face, fm)
        if des is None:
            continue
        for k, dd in zip(kps, des):
            u, v = k.pt
            b = axes[0] + ((u / size) * 2 - 1) * axes[1] + ((v / size) * 2 - 1) * axes[2]
            bearings.append(b / np.linalg.norm(b)); descs.append(dd)
    return np.array(bearings), np.array(descs, np.float32)

def rel_essential(gt, a, b):
    def pose(n):
        for g in gt["images"] + gt.get("test", []):
            if g["name"] == n:
                return np.array(g["R"], float), np.array(g["t"], float)
    (ra, ta), (rb, tb) = pose(a), pose(b)
    r = rb @ ra.T; t = tb - r @ ta
    t = t / np.linalg.norm(t)
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    return tx @ r

def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("capture"); ap.add_argument("--face", type=int, default=0)
    ap.add_argument("--mutual", action="store_true"); ap.add_argument("--ratio", type=float, default=0.8)
    a = ap.parse_args()
    gt = json.load(open(os.path.join(a.capture, "gt.json")))
    pairs = [l.split()[:2] for l in open(os.path.join(a.capture, "pairs.txt")) if l.strip() and not l.startswith("#")]
    cache = {}
    def feats(n):
        if n not in cache:
            stem = os.path.splitext(n)[0]
            cache[n] = features(os.path.join(a.capture, "images", n), a.face, os.path.join(a.capture, "masks", stem + ".png"))
        return cache[n]
    rows = []
    for na, nb in pairs:
        (ba, da), (bb, db) = feats(na), feats(nb)
        bf = cv2.BFMatcher(cv2.NORM_L2)
        ab = bf.knnMatch(da, db, k=2)
        ba_best = {m[0].queryIdx: m[0].trainIdx for m in bf.knnMatch(db, da, k=2)} if a.mutual else None
        good = [m[0] for m in ab if len(m) == 2 and m[0].distance < a.ratio * m[1].distance
                and (ba_best is None or ba_best.get(m[0].trainIdx) == m[0].queryIdx)]
        e = rel_essential(gt, na, nb)
        ok = 0
        for m in good:
            u1, u2 = ba[m.queryIdx], bb[m.trainIdx]
            l = e @ u1
            if math.degrees(math.asin(min(1.0, abs(u2 @ l) / np.linalg.norm(l)))) < 0.5:
                ok += 1
        rows.append((na, nb, len(ba), len(bb), len(good), ok))
        print(f"{na} {nb}: {len(ba)} / {len(bb)} features, {len(good)} matches, {ok} consistent", flush=True)
    raw = sum(r[4] for r in rows); ok = sum(r[5] for r in rows)
    print(f"total {ok}/{raw} consistent over {len(rows)} pairs")

if __name__ == "__main__":
    sys.exit(main())
