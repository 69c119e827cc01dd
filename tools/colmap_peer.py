#!/usr/bin/env python3
"""COLMAP (pycolmap 4.x) on the same capture and pairs as `im360-gpu sfm`,
in COLMAP's two panorama routes, scored by `im360-gpu eval` and printed in
one table beside ours.

Routes:
  erp  SIFT on the ERP images as they are, with COLMAP's native
       EQUIRECTANGULAR camera, matched on CAPTURE/pairs.txt, incremental mapping.
  rig  each panorama rendered into six 90-degree PINHOLE cube faces (by
       `im360-gpu cubemap`), SIFT per face, a known rig (the faces'
       rotations, shared centre) applied with pycolmap.apply_rig_config, face
       pairs from the panorama pairs (all 36 per pair) plus the faces of each
       panorama, rig-aware incremental mapping. Frames are written back as
       panorama poses (the +Z face is the rig's reference and the ERP frame).

    python3 tools/colmap_peer.py CAPTURE -o WORK [--ours OUT/sfm] [--routes erp,rig]

Wall time per route covers extraction, matching and mapping (not the cube
rendering). pycolmap runs SIFT and matching on the CPU here.
"""
import argparse
import json
import os
import shutil
import subprocess
import sys
import time

import numpy as np
import pycolmap

FACES = {  # face_from_pano rows (src/camera/cube.rs, CubeFace::axes)
    "posx": [[0, 0, -1], [0, 1, 0], [1, 0, 0]],
    "negx": [[0, 0, 1], [0, 1, 0], [-1, 0, 0]],
    "posy": [[1, 0, 0], [0, 0, -1], [0, 1, 0]],
    "negy": [[1, 0, 0], [0, 0, 1], [0, -1, 0]],
    "posz": [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
    "negz": [[-1, 0, 0], [0, 1, 0], [0, 0, -1]],
}


def read_pairs(capture):
    pairs = []
    for line in open(os.path.join(capture, "pairs.txt")):
        w = line.split()
        if len(w) >= 2 and not line.startswith("#"):
            pairs.append((w[0], w[1]))
    return pairs


def mapping_options():
    """Known calibration: the intrinsics (ERP has none; the cube faces are
    exact 90-degree pinholes) and the rig are held fixed, as ours are.
    COLMAP's defaults refine them, which on these captures drags the face
    focal lengths far from the truth."""
    o = pycolmap.IncrementalPipelineOptions()
    o.ba_refine_focal_length = False
    o.ba_refine_principal_point = False
    o.ba_refine_extra_params = False
    o.ba_refine_sensor_from_rig = False
    o.mapper.abs_pose_refine_focal_length = False
    o.mapper.abs_pose_refine_extra_params = False
    return o


def largest(maps):
    if not maps:
        return None
    return max(maps.values(), key=lambda r: r.num_reg_images())


def write_pano_model(path, names_poses, width, height):
    """Panorama poses as our COLMAP text model (images only), for `eval`."""
    os.makedirs(path, exist_ok=True)
    with open(os.path.join(path, "cameras.txt"), "w") as f:
        f.write(f"1 EQUIRECTANGULAR {width} {height} {width} {height}\n")
    with open(os.path.join(path, "images.txt"), "w") as f:
        for k, (name, pose) in enumerate(sorted(names_poses.items())):
            q = pose.rotation.quat  # x, y, z, w
            t = pose.translation
            f.write(f"{k + 1} {q[3]} {q[0]} {q[1]} {q[2]} {t[0]} {t[1]} {t[2]} 1 {name}\n\n")
    open(os.path.join(path, "points3D.txt"), "w").close()


def match_and_map(db, images, work, pairs):
    """Match exactly `pairs` (image names), then incremental mapping; the
    largest model, or None."""
    pairs_path = os.path.join(work, "pairs.txt")
    with open(pairs_path, "w") as f:
        f.writelines(f"{a} {b}\n" for a, b in pairs)
    po = pycolmap.ImportedPairingOptions()
    po.match_list_path = pairs_path
    pycolmap.match_image_pairs(db, pairing_options=po)
    out = os.path.join(work, "sparse")
    os.makedirs(out, exist_ok=True)
    return largest(pycolmap.incremental_mapping(db, images, out, mapping_options()))


def route_erp(capture, work, pairs):
    db = os.path.join(work, "database.db")
    images = os.path.join(capture, "images")
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "EQUIRECTANGULAR"
    w = pycolmap.Bitmap.read(os.path.join(images, pairs[0][0]), False).width
    h = w // 2
    reader.camera_params = f"{w},{h}"
    pycolmap.extract_features(db, images, camera_mode=pycolmap.CameraMode.SINGLE, reader_options=reader)
    rec = match_and_map(db, images, work, pairs)
    poses = {} if rec is None else {im.name: im.cam_from_world() for im in rec.images.values() if im.has_pose}
    return poses, (w, h)


def route_rig(capture, work, pairs, binary, face_size):
    images = os.path.join(capture, "images")
    faces_dir = os.path.join(work, "faces")
    names = sorted(os.listdir(images))
    for n in names:
        stem = os.path.splitext(n)[0]
        tmp = os.path.join(work, "cube_tmp")
        subprocess.run([binary, "cubemap", os.path.join(images, n), "-o", tmp, "--size", str(face_size)],
                       check=True, capture_output=True)
        for face in FACES:
            os.makedirs(os.path.join(faces_dir, face), exist_ok=True)
            shutil.move(os.path.join(tmp, f"{stem}_{face}.png"), os.path.join(faces_dir, face, f"{stem}.png"))
    size = pycolmap.Bitmap.read(os.path.join(faces_dir, "posz", os.path.splitext(names[0])[0] + ".png"), False).width
    t0 = time.time()
    db_path = os.path.join(work, "database.db")
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "PINHOLE"
    f = size / 2.0
    reader.camera_params = f"{f},{f},{f},{f}"
    pycolmap.extract_features(db_path, faces_dir, camera_mode=pycolmap.CameraMode.PER_FOLDER, reader_options=reader)
    cams = []
    # The reference sensor comes first (COLMAP requires it).
    for face, rows in sorted(FACES.items(), key=lambda kv: kv[0] != "posz"):
        c = pycolmap.RigConfigCamera()
        c.image_prefix = face + "/"
        c.ref_sensor = face == "posz"
        if face != "posz":
            c.cam_from_rig = pycolmap.Rigid3d(np.hstack([np.array(rows, float), np.zeros((3, 1))]))
        cams.append(c)
    cfg = pycolmap.RigConfig()
    cfg.cameras = cams
    db = pycolmap.Database.open(db_path) if hasattr(pycolmap.Database, "open") else pycolmap.Database(db_path)
    pycolmap.apply_rig_config([cfg], db)
    db.close()
    stem = lambda n: os.path.splitext(n)[0] + ".png"
    face_pairs = set()
    for a, b in pairs:
        for fa in FACES:
            for fb in FACES:
                face_pairs.add((f"{fa}/{stem(a)}", f"{fb}/{stem(b)}"))
    for n in names:
        fl = list(FACES)
        for i in range(6):
            for j in range(i + 1, 6):
                face_pairs.add((f"{fl[i]}/{stem(n)}", f"{fl[j]}/{stem(n)}"))
    rec = match_and_map(db_path, faces_dir, work, sorted(face_pairs))
    poses = {}
    if rec is not None:
        for im in rec.images.values():
            if im.has_pose and im.name.startswith("posz/"):
                pano = [n for n in names if stem(n) == im.name[5:]][0]
                poses[pano] = im.cam_from_world()
        # Frames whose +Z face was not kept still have a rig pose: recover it from any face.
        for im in rec.images.values():
            face, n = im.name.split("/", 1)
            pano = [p for p in names if stem(p) == n][0]
            if im.has_pose and pano not in poses:
                r = np.array(FACES[face], float)
                cfw = im.cam_from_world().matrix()
                rig = np.hstack([r.T @ cfw[:, :3], (r.T @ cfw[:, 3:])])
                poses[pano] = pycolmap.Rigid3d(rig)
    width = pycolmap.Bitmap.read(os.path.join(images, names[0]), False).width
    return poses, (width, width // 2), time.time() - t0


def evaluate(binary, capture, model):
    out = subprocess.run([binary, "eval", "--gt", capture, "--model", model, "--json", model + ".eval.json"],
                         capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"im360-gpu eval failed on {model}: {out.stderr}")
    return json.load(open(model + ".eval.json"))["poses"]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("capture")
    ap.add_argument("-o", "--output", required=True)
    ap.add_argument("--ours", help="our OUT/sfm model, to set beside the peers")
    ap.add_argument("--ours-seconds", type=float, help="our end-to-end wall time, for the table")
    ap.add_argument("--routes", default="erp,rig")
    ap.add_argument("--bin", default="target/release/im360-gpu")
    ap.add_argument("--face-size", type=int, default=512, help="cube face size of the rig route (pixels)")
    a = ap.parse_args()
    pairs = read_pairs(a.capture)
    rows = []
    for route in a.routes.split(","):
        work = os.path.join(a.output, route)
        shutil.rmtree(work, ignore_errors=True)
        os.makedirs(work)
        t0 = time.time()
        if route == "erp":
            poses, size = route_erp(a.capture, work, pairs)
            secs = time.time() - t0
        elif route == "rig":
            poses, size, secs = route_rig(a.capture, work, pairs, a.bin, a.face_size)
        else:
            raise SystemExit(f"unknown route {route!r}: expected erp or rig")
        model = os.path.join(work, "model")
        write_pano_model(model, poses, *size)
        rows.append((f"pycolmap {pycolmap.__version__} {route}", evaluate(a.bin, a.capture, model), secs))
    if a.ours:
        rows.append(("im360-gpu", evaluate(a.bin, a.capture, a.ours), a.ours_seconds))
    print(f"{'method':28} {'registered':>10} {'AUC@3':>7} {'AUC@5':>7} {'AUC@10':>7} {'med rot':>8} {'seconds':>8}")
    for name, r, secs in rows:
        auc = r["auc"]  # at 1, 3, 5, 10 degrees
        rot = r.get("median_rotation_error_deg")
        print(f"{name:28} {r['registered']:>4}/{r['total']:<5} {auc[1]:7.1f} {auc[2]:7.1f} {auc[3]:7.1f} "
              f"{(rot if rot is not None else float('nan')):8.2f} {(secs if secs is not None else float('nan')):8.1f}")


if __name__ == "__main__":
    sys.exit(main())
