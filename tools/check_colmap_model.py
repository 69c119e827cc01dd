#!/usr/bin/env python3
"""Load a COLMAP text model with pycolmap 4.x and check it is what
`im360-gpu sfm` promises: EQUIRECTANGULAR cameras, the expected number of
registered images, points with tracks, and a reprojection error that agrees
with ours. Exit status 0 when it loads and passes, 1 otherwise.

    python3 tools/check_colmap_model.py OUT/sfm --images 3 [--max-error-px 2]
    python3 tools/check_colmap_model.py OUT/sfm/cubemap --images 18 --camera-model PINHOLE
"""
import argparse
import sys

import pycolmap


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("model")
    ap.add_argument("--images", type=int, help="expected registered images")
    ap.add_argument("--max-error-px", type=float, default=2.0)
    ap.add_argument("--camera-model", default="EQUIRECTANGULAR", help="PINHOLE for the OUT/sfm/cubemap rig")
    a = ap.parse_args()
    rec = pycolmap.Reconstruction(a.model)
    problems = []
    models = {str(c.model).split(".")[-1] for c in rec.cameras.values()}
    if models != {a.camera_model}:
        problems.append(f"camera models {models}, expected {a.camera_model} only")
    if a.images is not None and rec.num_reg_images() != a.images:
        problems.append(f"{rec.num_reg_images()} registered images, expected {a.images}")
    if rec.num_points3D() == 0:
        problems.append("no 3D points")
    err = rec.compute_mean_reprojection_error()
    if not err <= a.max_error_px:
        problems.append(f"mean reprojection error {err:.3f} px is over {a.max_error_px}")
    print(f"{a.model}: pycolmap {pycolmap.__version__}: {rec.num_reg_images()} images, {rec.num_points3D()} points, "
          f"mean track length {rec.compute_mean_track_length():.2f}, reprojection error {err:.3f} px")
    for p in problems:
        print(f"error: {p}", file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
