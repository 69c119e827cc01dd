//! Planar completion of a view's depth prior. Photometric stereo finds no
//! depth on untextured walls and ceilings, the larger part of an indoor
//! panorama; but the lines around them (corners, skirting, the ceiling's
//! edge, door frames) are matched, and they lie on those planes. Planes are
//! found by sequential RANSAC on the view's matched points; a plane is
//! *structural* (a room boundary rather than a table top) when almost no
//! matched point lies behind it along its ray. From inside a convex room
//! every ray leaves through the nearest boundary plane it crosses, so each
//! pixel without depth takes the nearest crossing of a structural plane.
//! Inverse depth on a plane is linear in the bearing: exact for planar
//! rooms, and the normals are the planes' own.

use crate::scene::camera::{Erp, Pose};
use glam::DVec3;
use rand::{Rng, SeedableRng};

#[derive(Clone, Copy, Debug)]
pub struct PlanarOptions {
    pub max_planes: usize,
    /// A point is on a plane within `abs_tol + rel_tol * depth`.
    pub abs_tol: f64,
    pub rel_tol: f64,
    /// Least inliers of a plane, absolute and as a share of the matched points.
    pub min_inliers: usize,
    pub min_share: f64,
    /// Most matched points behind a structural plane, as a share of those whose rays cross it.
    pub max_behind: f64,
    /// Least ratio of the inliers' second to first spread (not a line).
    pub min_spread: f64,
    pub iterations: usize,
    /// Points RANSAC draws from (a deterministic stride when there are more).
    pub max_points: usize,
    pub min_depth: f64,
    pub max_depth: f64,
    /// The vertical in the camera frame, for levelled panoramas (the ERP's
    /// -y): planes are then drawn as horizontal (one point) or vertical
    /// (two points), far more robust on the noisy lines that bound walls
    /// than three free points. `None`: free planes only.
    pub up: Option<DVec3>,
    pub seed: u64,
    /// Planes found over all views' points together (`global_planes`);
    /// `None`: each view's own planes only.
    pub shared: Option<SharedPlaneOptions>,
}

/// The search over all views' points: more points and planes than one
/// view's, a smaller share of them per plane (a wall seen by two views of
/// twenty), and how far a plane reaches beyond its inliers.
#[derive(Clone, Copy, Debug)]
pub struct SharedPlaneOptions {
    pub max_points: usize,
    pub max_planes: usize,
    pub min_share: f64,
    pub margin: f64,
    /// Walls too, not only floors and ceilings.
    pub vertical: bool,
    /// Most of a view's points behind a shared plane (of those whose rays
    /// cross its patch) for it to bound the view's room: looser than
    /// `max_behind`, as the plane itself rests on many views, and stereo on
    /// a smoothly lit ceiling puts a fifth to a third of its depths beyond
    /// it (another room's floor seen across a wall has most of the view's
    /// points behind it).
    pub max_behind: f64,
    /// Most angle between a camera's vertical and the cameras' mean, degrees,
    /// for planes to be drawn as horizontal and vertical.
    pub max_tilt_deg: f64,
    /// Also look for walls along the building's two horizontal axes
    /// (`manhattan_walls`), when most wall normals follow them.
    pub manhattan: bool,
}

impl Default for SharedPlaneOptions {
    fn default() -> Self {
        Self {
            max_points: 24000,
            max_planes: 8,
            min_share: 0.01,
            margin: 0.3,
            vertical: true,
            max_behind: 0.5,
            max_tilt_deg: 5.0,
            manhattan: true,
        }
    }
}

impl Default for PlanarOptions {
    fn default() -> Self {
        Self {
            max_planes: 12,
            abs_tol: 0.01,
            rel_tol: 0.01,
            min_inliers: 30,
            min_share: 0.02,
            max_behind: 0.03,
            min_spread: 0.05,
            iterations: 600,
            max_points: 6000,
            min_depth: 0.1,
            max_depth: 100.0,
            up: Some(DVec3::NEG_Y),
            seed: 0,
            shared: Some(SharedPlaneOptions::default()),
        }
    }
}

/// A plane `n . x = dist` in the camera frame, `dist > 0` (facing away
/// from the camera at the origin).
#[derive(Clone, Copy, Debug)]
struct Plane {
    n: DVec3,
    dist: f64,
}

impl Plane {
    fn through(a: DVec3, b: DVec3, c: DVec3) -> Option<Self> {
        let n = (b - a).cross(c - a);
        let len = n.length();
        if len < 1e-9 {
            return None;
        }
        Some(Self::facing_away(n / len, a))
    }

    /// The plane with unit normal `n` through `x`, `dist >= 0`.
    fn facing_away(n: DVec3, x: DVec3) -> Self {
        let dist = n.dot(x);
        if dist >= 0.0 {
            Plane { n, dist }
        } else {
            Plane { n: -n, dist: -dist }
        }
    }

    /// Least-squares plane and the ratio of its points' second to first spread.
    fn fit(points: &[DVec3]) -> Option<(Self, f64)> {
        let (mean, vals, n) = principal_axes(points);
        let spread = (vals[1].max(0.0) / vals[2].max(1e-30)).sqrt();
        Some((Self::facing_away(n, mean), spread))
    }

    fn residual(&self, x: DVec3) -> f64 {
        (self.n.dot(x) - self.dist).abs()
    }

    fn depth(&self, u: DVec3) -> Option<f64> {
        let c = self.n.dot(u);
        (c > 1e-6).then(|| self.dist / c)
    }
}

/// Mean, scatter eigenvalues (ascending) and the least-spread axis (the
/// plane normal) of `points`.
pub(crate) fn principal_axes(points: &[DVec3]) -> (DVec3, [f64; 3], DVec3) {
    let mean = points.iter().copied().sum::<DVec3>() / points.len() as f64;
    let mut cov = [[0.0; 3]; 3];
    for x in points {
        let e = (*x - mean).to_array();
        for (i, row) in cov.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v += e[i] * e[j];
            }
        }
    }
    let (vals, vecs) = crate::linalg::sym_eigen(&cov);
    (mean, vals, DVec3::from_array(vecs[0]))
}

/// A plane found across all views, in the world frame, with the extent of
/// its inliers: a wall of one room must not stand in for the wall of
/// another that only its infinite extension crosses.
#[derive(Clone, Copy, Debug)]
pub struct PlanePatch {
    /// `n . x = dist` in the world frame, `n` towards the cameras that saw it.
    n: DVec3,
    dist: f64,
    /// In-plane axes and the inliers' range along each, grown by `margin`.
    axes: [DVec3; 2],
    lo: [f64; 2],
    hi: [f64; 2],
}

impl PlanePatch {
    /// This plane in a camera's frame, facing away from it; `None` when
    /// the camera stands behind it (it sees the wall's other face, if any).
    fn in_camera(&self, pose: &Pose) -> Option<Plane> {
        let dist = self.n.dot(pose.center()) - self.dist;
        (dist > 1e-3).then(|| Plane { n: -(pose.rotation * self.n), dist })
    }

    /// `(n, dist)`: the plane `n . x = dist`, `n` towards its observers.
    pub fn plane(&self) -> (DVec3, f64) {
        (self.n, self.dist)
    }

    #[cfg(test)]
    pub(crate) fn unbounded(n: DVec3, dist: f64) -> Self {
        let a0 = n.any_orthonormal_vector();
        Self { n, dist, axes: [a0, n.cross(a0)], lo: [f64::NEG_INFINITY; 2], hi: [f64::INFINITY; 2] }
    }

    fn contains(&self, x_world: DVec3) -> bool {
        (0..2).all(|k| (self.lo[k]..=self.hi[k]).contains(&self.axes[k].dot(x_world)))
    }
}

/// A view's stereo points: its matched pixels' depths along their bearings,
/// in the camera frame, in pixel order.
fn camera_points(depth: &[f32], width: u32, height: u32) -> Vec<DVec3> {
    let erp = Erp::new(width, height);
    let w = width as usize;
    depth
        .iter()
        .enumerate()
        .filter(|(_, d)| **d > 0.0)
        .map(|(p, d)| *d as f64 * erp.pixel_center_bearing((p % w) as u32, (p / w) as u32))
        .collect()
}

/// Planes over the stereo points of all views together (`depths[i]` is
/// view i's depth map, `width` x `height`, 0: none, and `normals[i]` its
/// world-space normals, zero: none). A floor, a ceiling or
/// a wall that one view sees too obliquely or too plainly to find is found
/// on the points of the views that see it better. With levelled
/// panoramas (`o.up`, the vertical in each camera's frame, the same in the
/// world for every camera) planes are drawn as horizontal and vertical.
pub fn global_planes(
    depths: &[&[f32]],
    normals: &[&[[f32; 3]]],
    poses: &[Pose],
    width: u32,
    height: u32,
    o: &PlanarOptions,
) -> Vec<PlanePatch> {
    let Some(so) = o.shared else { return vec![] };
    let (mut pts, mut tol, mut eyes, mut dirs) = (vec![], vec![], vec![], vec![]);
    for ((depth, view_normals), pose) in depths.iter().zip(normals).zip(poses) {
        let inv = pose.inverse();
        let with_depth = depth.iter().zip(view_normals.iter()).filter(|(d, _)| **d > 0.0).map(|(_, n)| DVec3::from(n.map(f64::from)));
        for (x, n) in camera_points(depth, width, height).into_iter().zip(with_depth) {
            pts.push(inv.transform(x));
            tol.push(o.abs_tol + o.rel_tol * x.length());
            eyes.push(pose.center());
            dirs.push(n.normalize_or_zero());
        }
    }
    if pts.is_empty() {
        return vec![];
    }
    let up = world_up(poses, o);
    if up.is_none() && !so.vertical {
        return vec![];
    }
    let stride = pts.len().div_ceil(so.max_points.max(1)).max(1);
    let pts: Vec<DVec3> = pts.into_iter().step_by(stride).collect();
    let tol: Vec<f64> = tol.into_iter().step_by(stride).collect();
    let eyes: Vec<DVec3> = eyes.into_iter().step_by(stride).collect();
    let dirs: Vec<DVec3> = dirs.into_iter().step_by(stride).collect();
    let need = o.min_inliers.max((so.min_share * pts.len() as f64).ceil() as usize);
    let found = sequential_ransac(
        &pts,
        &tol,
        up,
        need,
        Frame::World { eyes: &eyes, normals: &dirs, vertical: so.vertical },
        &PlanarOptions { max_planes: so.max_planes, ..*o },
    );
    let mut patches: Vec<PlanePatch> = found
        .into_iter()
        .filter(|f| f.spread >= o.min_spread)
        .map(|f| {
            let patch = patch_of(f.plane.n, f.plane.dist, f.inliers.iter().map(|&i| pts[i]), up, so.margin);
            log::debug!(
                "shared plane n {:.3?} dist {:.2}: {} inliers, extent {:.2?} .. {:.2?}",
                f.plane.n,
                f.plane.dist,
                f.inliers.len(),
                patch.lo,
                patch.hi
            );
            patch
        })
        .collect();
    if let Some(up) = up.filter(|_| so.manhattan && so.vertical) {
        let walls = manhattan_walls(&pts, &tol, &eyes, &dirs, up, &patches, o);
        log::debug!("{} Manhattan walls", walls.len());
        patches.extend(walls);
    }
    patches
}

/// The world's vertical: the mean of the cameras' (`o.up` in each camera's
/// frame), when every camera is within `max_tilt_deg` of it.
pub fn world_up(poses: &[Pose], o: &PlanarOptions) -> Option<DVec3> {
    let so = o.shared.unwrap_or_default();
    o.up.and_then(|u| {
        let ups: Vec<DVec3> = poses.iter().map(|p| p.rotation.transpose() * u).collect();
        let mean = ups.iter().sum::<DVec3>().normalize_or_zero();
        ups.iter().all(|v| v.angle_between(mean).to_degrees() <= so.max_tilt_deg).then_some(mean)
    })
}

/// The patch of `inliers` on the plane `n . x = dist` (world frame), grown
/// by `margin`: its in-plane axes are the vertical's projection (when the
/// plane is not horizontal) and the one across.
fn patch_of(n: DVec3, dist: f64, inliers: impl Iterator<Item = DVec3>, up: Option<DVec3>, margin: f64) -> PlanePatch {
    let wall = up.is_some_and(|u| n.dot(u).abs() < 0.5);
    let a0 = match up {
        Some(u) if wall => u,
        _ => n.any_orthonormal_vector(),
    };
    let a0 = (a0 - n * a0.dot(n)).normalize();
    let axes = [a0, n.cross(a0)];
    let pts: Vec<DVec3> = inliers.collect();
    let mut lo = [f64::INFINITY; 2];
    let mut hi = [f64::NEG_INFINITY; 2];
    for k in 0..2 {
        let mut v: Vec<f64> = pts.iter().map(|x| axes[k].dot(*x)).collect();
        v.sort_by(f64::total_cmp);
        // Only a wall's height is trimmed: a panorama's points on a floor
        // thin out towards its far edges, which trimming would cut.
        let trim = if wall && k == 0 { (PATCH_TRIM * v.len() as f64) as usize } else { 0 };
        if let (Some(a), Some(b)) = (v.get(trim), v.len().checked_sub(1 + trim).and_then(|i| v.get(i))) {
            lo[k] = a - margin;
            hi[k] = b + margin;
        }
    }
    PlanePatch { n, dist, axes, lo, hi }
}

/// Share of a wall patch's inliers left out at its top and its bottom
/// before its height is taken: on photoreal homes a few stray stereo points
/// far below the floor lie on a wall's plane by chance, and stretched its
/// patch metres down, where it then stood in for the floor.
const PATCH_TRIM: f64 = 0.03;

/// Histogram bin of the wall search, metres.
const WALL_BIN: f64 = 0.02;
/// How many times more of the points with a horizontal normal must follow
/// the axes (within `WALL_AXIS_DEG`) than would if their directions were
/// uniform, for the building to count as Manhattan. Stereo normals are
/// noisy: on `apartment` a third of them are within 5 degrees, three times
/// the uniform share, and the rest spread evenly.
const MANHATTAN_RATIO: f64 = 2.0;
const WALL_AXIS_DEG: f64 = 5.0;
/// Gap along a wall between inliers that splits it into two patches, metres.
const WALL_GAP: f64 = 1.0;
/// Least inliers of a wall as a share of the points: on `apartment` (with
/// ground-truth poses, 256x128 priors) 0.2% let furniture faces in (73.9%
/// of the pixels within 5 cm), 0.3% gave 77.4%, 0.4% 75.6%, 0.6% 69.0%.
const WALL_MIN_SHARE: f64 = 0.003;
/// How far a wall reaches beyond its inliers, metres: less than a free
/// plane's (`SharedPlaneOptions::margin`), as a wall patch here may be a
/// cupboard's front, which must not stand in for the wall above it.
const WALL_MARGIN: f64 = 0.1;

/// Walls along the building's two horizontal axes. Sequential RANSAC over
/// free vertical planes needs two points on the same wall, and finds the
/// few walls with many points; a plain wall has few (its corners, its
/// lines at the floor and ceiling, a frame), too few to stand out among
/// the furniture's. Most buildings are Manhattan: taking the axes from the
/// strongest wall already found, a wall is a peak in a histogram of the
/// points' offsets along one of four normals, counting only points that
/// face that way, as seen from their camera. The peaks become patches
/// split where their inliers leave a gap of a metre. Nothing is added when
/// the points' normals do not follow the axes (a building that is not
/// Manhattan) or when no wall was found to take them from.
#[allow(clippy::too_many_arguments)]
fn manhattan_walls(
    pts: &[DVec3],
    tol: &[f64],
    eyes: &[DVec3],
    normals: &[DVec3],
    up: DVec3,
    found: &[PlanePatch],
    o: &PlanarOptions,
) -> Vec<PlanePatch> {
    let horizontal = |v: DVec3| (v - up * v.dot(up)).normalize_or_zero();
    let Some(axis) = found
        .iter()
        .filter(|p| p.n.dot(up).abs() < 0.1)
        .max_by(|a, b| (a.hi[1] - a.lo[1]).total_cmp(&(b.hi[1] - b.lo[1])))
        .map(|p| horizontal(p.n))
    else {
        return vec![];
    };
    let dirs = [axis, -axis, up.cross(axis), -up.cross(axis)];
    let (cos_axis, min_cos) = (WALL_AXIS_DEG.to_radians().cos(), MAX_NORMAL_DEG.to_radians().cos());
    let flat: Vec<DVec3> = normals.iter().filter(|n| **n != DVec3::ZERO && n.dot(up).abs() < 0.5).map(|n| horizontal(*n)).collect();
    let along = flat.iter().filter(|n| dirs.iter().any(|d| d.dot(**n) >= cos_axis)).count();
    let uniform = WALL_AXIS_DEG / 45.0;
    if flat.is_empty() || (along as f64) < MANHATTAN_RATIO * uniform * flat.len() as f64 {
        log::debug!("no Manhattan walls: {along} of {} horizontal normals follow the axes", flat.len());
        return vec![];
    }
    let need = o.min_inliers.max((WALL_MIN_SHARE * pts.len() as f64).ceil() as usize);
    let mut out = vec![];
    for n in dirs {
        // Points on a wall facing n: their normal agrees (or is unknown: a
        // wall's points are mostly its creases and edges) and their camera
        // stands in front.
        let cand: Vec<usize> = (0..pts.len())
            .filter(|&k| normals[k] == DVec3::ZERO || normals[k].dot(n) >= min_cos)
            .filter(|&k| n.dot(eyes[k] - pts[k]) > 0.0)
            .collect();
        if cand.len() < need {
            continue;
        }
        let off = |k: usize| n.dot(pts[k]);
        let lo = cand.iter().map(|&k| off(k)).fold(f64::INFINITY, f64::min);
        let bins = ((cand.iter().map(|&k| off(k)).fold(f64::NEG_INFINITY, f64::max) - lo) / WALL_BIN) as usize + 1;
        let mut hist = vec![0usize; bins];
        for &k in &cand {
            hist[((off(k) - lo) / WALL_BIN) as usize] += 1;
        }
        let mut used = vec![false; bins];
        loop {
            // Three bins together, so a wall on a bin edge still counts whole.
            let window = |b: usize| (b.saturating_sub(1)..(b + 2).min(bins)).map(|i| hist[i]).sum::<usize>();
            let Some(peak) = (0..bins).filter(|&b| !used[b]).max_by_key(|&b| (window(b), std::cmp::Reverse(b))) else { break };
            if window(peak) < need {
                break;
            }
            let centre = lo + (peak as f64 + 0.5) * WALL_BIN;
            // A wall's other peaks within 10 cm are its frames and noise.
            used[peak.saturating_sub(5)..(peak + 6).min(bins)].fill(true);
            // The window follows the inliers' mean: a bin's centre may be a
            // centimetre off the wall, and the mean of a window off centre
            // leans towards it.
            let within =
                |c: f64| -> Vec<usize> { cand.iter().copied().filter(|&k| (off(k) - c).abs() <= WALL_BIN * 1.5 + tol[k]).collect() };
            let mut inliers = within(centre);
            for _ in 0..3 {
                let mean = inliers.iter().map(|&k| off(k)).sum::<f64>() / inliers.len().max(1) as f64;
                inliers = within(mean);
            }
            if inliers.is_empty() {
                continue;
            }
            // A third of them must face the wall's way: a stripe of
            // unknown normals across a floor is no wall.
            if 3 * inliers.iter().filter(|&&k| normals[k] != DVec3::ZERO).count() < need {
                continue;
            }
            let dist = inliers.iter().map(|&k| off(k)).sum::<f64>() / inliers.len() as f64;
            if found.iter().any(|p| p.n.dot(n) > 0.985 && (p.dist - dist).abs() < 2.0 * WALL_BIN) {
                continue;
            }
            // Split along the wall's horizontal axis where the inliers leave a gap.
            let across = n.cross(up);
            inliers.sort_by(|a, b| across.dot(pts[*a]).total_cmp(&across.dot(pts[*b])));
            for run in inliers.chunk_by(|a, b| across.dot(pts[*b]) - across.dot(pts[*a]) < WALL_GAP) {
                let run_pts: Vec<DVec3> = run.iter().map(|&k| pts[k]).collect();
                if run.len() < need || Plane::fit(&run_pts).is_none_or(|(_, spread)| spread < o.min_spread) {
                    continue;
                }
                log::debug!("Manhattan wall n {n:.3?} dist {dist:.2}: {} inliers", run.len());
                out.push(patch_of(n, dist, run_pts.iter().copied(), Some(up), WALL_MARGIN));
            }
        }
    }
    out
}

/// Fill the empty pixels (depth 0) of `depth` / `normals` (world frame) of
/// a `width` x `height` view with pose `pose`. `fillable[p]` says whether a
/// pixel may be filled (e.g. not masked). The planes are the view's own
/// and those of `shared` (from `global_planes`) that are structural for it.
/// Returns the number filled.
#[allow(clippy::too_many_arguments)]
pub fn complete(
    depth: &mut [f32],
    normals: &mut [[f32; 3]],
    width: u32,
    height: u32,
    pose: &Pose,
    fillable: &[bool],
    shared: &[PlanePatch],
    o: &PlanarOptions,
) -> usize {
    let erp = Erp::new(width, height);
    let w = width as usize;
    let bearing = |p: usize| erp.pixel_center_bearing((p % w) as u32, (p / w) as u32);
    let pts = camera_points(depth, width, height);
    // Own planes (patches in the camera frame), then the shared ones (patches
    // in the world frame). Each fills only as far as its inliers reach: on
    // photoreal homes stereo finds a wall's points but few of the plain
    // floor's and ceiling's, and an unbounded wall then stood in for them.
    let own = structural_planes(&pts, o);
    let mut planes: Vec<(Plane, &PlanePatch, bool)> = own.iter().map(|(p, patch)| (*p, patch, false)).collect();
    let loose = PlanarOptions { max_behind: o.shared.map_or(o.max_behind, |s| s.max_behind), ..*o };
    let world_from_cam = pose.rotation.transpose();
    let c = pose.center();
    for patch in shared {
        let through_patch = |x: DVec3| patch.contains(c + world_from_cam * x);
        if let Some(pl) = patch.in_camera(pose).filter(|pl| is_structural(pl, &pts, &loose, through_patch)) {
            planes.push((pl, patch, true));
        }
    }
    if planes.is_empty() {
        return 0;
    }
    let mut filled = 0;
    for p in 0..depth.len() {
        if depth[p] > 0.0 || !fillable[p] {
            continue;
        }
        let u = bearing(p);
        let hit = planes
            .iter()
            .filter_map(|(pl, patch, world)| {
                let d = pl.depth(u)?;
                let x = if *world { c + world_from_cam * (d * u) } else { d * u };
                patch.contains(x).then_some((d, pl))
            })
            .min_by(|a, b| a.0.total_cmp(&b.0));
        if let Some((d, pl)) = hit.filter(|(d, _)| (o.min_depth..=o.max_depth).contains(d)) {
            depth[p] = d as f32;
            normals[p] = (world_from_cam * -pl.n).as_vec3().to_array();
            filled += 1;
        }
    }
    filled
}

/// Where a sequential RANSAC runs. In one camera's frame (one view's
/// points) planes are kept off the camera and a plane is the same as one
/// found before within 10% of its distance. Over all views in the world
/// frame, with a vertical, only horizontal and vertical planes are drawn
/// and refitted (the noise left on a floor after its plane took the inliers
/// otherwise makes slightly tilted floors). There each point carries the
/// centre of the camera that saw it (`eyes`), and a plane faces its
/// observers: its normal points to the side they stand on, only points
/// seen from that side are its inliers, and a plane is the same as one
/// found before that faces the same way within `SAME_WORLD` (so the two
/// faces of a thin wall stay two planes, and the noise around one face
/// does not make more). Each point also carries its surface normal (zero:
/// unknown), and a point whose normal is more than `MAX_NORMAL_DEG` off a
/// plane's is not its inlier: a horizontal slice through four walls
/// gathers as many points as a floor, none of them facing up.
#[derive(Clone, Copy)]
enum Frame<'a> {
    Camera,
    World { eyes: &'a [DVec3], normals: &'a [DVec3], vertical: bool },
}

/// One plane of a sequential RANSAC, with its inliers (indices).
struct Found {
    plane: Plane,
    spread: f64,
    inliers: Vec<usize>,
}

/// Sequential RANSAC for planes on `pts` (each with its tolerance `tol`).
/// With `up`, planes are drawn as horizontal (one point) or vertical (two
/// points) more often than free (see `Frame` for the rest).
fn sequential_ransac(pts: &[DVec3], tol: &[f64], up: Option<DVec3>, need: usize, frame: Frame, o: &PlanarOptions) -> Vec<Found> {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(o.seed);
    let mut free: Vec<usize> = (0..pts.len()).collect();
    let mut out: Vec<Found> = vec![];
    let (eyes, normals, vertical) = match frame {
        Frame::World { eyes, normals, vertical } => (Some(eyes), Some(normals), vertical),
        Frame::Camera => (None, None, true),
    };
    let min_cos = MAX_NORMAL_DEG.to_radians().cos();
    let oriented = |pl: &Plane, k: usize| normals.is_none_or(|n| n[k] == DVec3::ZERO || n[k].dot(pl.n).abs() >= min_cos);
    // Towards the eye of point k (world frame).
    let facing = |pl: Plane, k: usize| match eyes {
        Some(e) if pl.n.dot(e[k] - pts[k]) < 0.0 => Plane { n: -pl.n, dist: -pl.dist },
        _ => pl,
    };
    let seen_from_front = |pl: &Plane, k: usize| eyes.is_none_or(|e| pl.n.dot(e[k]) > pl.dist);
    let on = |pl: &Plane, k: usize, scale: f64| pl.residual(pts[k]) <= scale * tol[k] && seen_from_front(pl, k) && oriented(pl, k);
    let through = |a: DVec3, b: DVec3, c: DVec3| {
        let pl = Plane::through(a, b, c)?;
        (eyes.is_some() || pl.dist > 1e-3).then_some(pl)
    };
    // With a vertical, planes are only horizontal or vertical, in a view's
    // frame too: on a photoreal home almost no free plane a view found was
    // right (1 to 3% of their fills within 10 cm).
    let levelled = up.is_some();
    for _ in 0..o.max_planes {
        if free.len() < need.max(3) {
            break;
        }
        let mut best: Option<(usize, Plane)> = None;
        for _ in 0..o.iterations {
            // The first point is unexplained; the other two come from its
            // neighbourhood in pixel order half of the time (same surface,
            // more often), from anywhere otherwise.
            let i = free[rng.random_range(0..free.len())];
            let local = rng.random_bool(0.5);
            let other = |r: &mut rand_pcg::Pcg64| {
                if local {
                    let span = 64.min(pts.len() - 1);
                    pts[(i + pts.len() - span / 2 + r.random_range(0..=span)) % pts.len()]
                } else {
                    pts[r.random_range(0..pts.len())]
                }
            };
            let (a, b, c) = (pts[i], other(&mut rng), other(&mut rng));
            let pl = match up {
                // A third horizontal, a half vertical, the rest free.
                Some(up) => match rng.random_range(0..6) {
                    _ if !vertical => through(a, a + up.any_orthonormal_vector(), a + up.cross(up.any_orthonormal_vector())),
                    0 | 1 => through(a, a + up.any_orthonormal_vector(), a + up.cross(up.any_orthonormal_vector())),
                    2..=4 => through(a, b, b + up),
                    _ if levelled => through(a, b, b + up),
                    _ => through(a, b, c),
                },
                None => through(a, b, c),
            };
            let Some(pl) = pl else { continue };
            let pl = facing(pl, i);
            // Scored on all points, so that a wall keeps the crease it
            // shares with a plane found before it; found planes are not
            // found again.
            let same = |q: &Plane| match frame {
                Frame::Camera => q.n.dot(pl.n) > 0.985 && (q.dist - pl.dist).abs() < 0.1 * q.dist.max(0.1),
                Frame::World { .. } => q.n.dot(pl.n) > 0.985 && q.residual(a) < SAME_WORLD,
            };
            if out.iter().any(|q| same(&q.plane)) {
                continue;
            }
            let count = (0..pts.len()).filter(|&k| on(&pl, k, 1.0)).count();
            if best.is_none_or(|(n, _)| count > n) {
                best = Some((count, pl));
            }
        }
        let Some((count, pl)) = best else { break };
        let fresh = free.iter().filter(|&&k| on(&pl, k, 1.0)).count();
        if count < need || 3 * fresh < need {
            break;
        }
        // Refit on every point near it (a crease point belongs to both planes).
        // Then again on the points within half the tolerance: points of a
        // neighbouring plane near the crease pull the first fit.
        let near = |pl: &Plane, scale: f64| -> Vec<usize> { (0..pts.len()).filter(|&k| on(pl, k, scale)).collect() };
        let refit = |pl: Plane, scale: f64| {
            let idx = near(&pl, scale);
            let inliers: Vec<DVec3> = idx.iter().map(|&k| pts[k]).collect();
            let (fit, spread) = (idx.len() >= 3).then(|| Plane::fit(&inliers)).flatten()?;
            match up.filter(|_| levelled) {
                // Keep the drawn orientation: horizontal stays horizontal,
                // vertical stays vertical.
                Some(up) => {
                    let n = if pl.n.dot(up).abs() > 0.5 { up } else { (fit.n - up * fit.n.dot(up)).normalize_or_zero() };
                    let mean = inliers.iter().copied().sum::<DVec3>() / inliers.len() as f64;
                    // Facing the way the drawn plane faced.
                    let n = if n.dot(pl.n) < 0.0 { -n } else { n };
                    (n.length() > 0.5).then(|| (Plane { n, dist: n.dot(mean) }, spread))
                }
                None if eyes.is_some() => {
                    let n = if fit.n.dot(pl.n) < 0.0 { -fit.n } else { fit.n };
                    let mean = inliers.iter().copied().sum::<DVec3>() / inliers.len() as f64;
                    Some((Plane { n, dist: n.dot(mean) }, spread))
                }
                None => Some((fit, spread)),
            }
        };
        let (pl, spread) = refit(pl, 1.0).and_then(|(p, _)| refit(p, 0.5)).and_then(|(p, _)| refit(p, 0.25)).unwrap_or((pl, 0.0));
        free.retain(|&k| !on(&pl, k, 1.0));
        out.push(Found { plane: pl, spread, inliers: near(&pl, 1.0) });
    }
    out
}

/// Most angle between a point's own normal and a world plane's for it to be an inlier.
const MAX_NORMAL_DEG: f64 = 30.0;

/// Offset under which two parallel world planes facing the same way are
/// one: the depth noise of stereo a few metres away.
const SAME_WORLD: f64 = 0.3;

/// Whether almost none of the view's points (camera frame) lie behind
/// `pl` along their rays: a room boundary rather than a table top.
/// `crosses_at(x)` says whether the ray to `x` counts, from where it
/// crosses the plane (a bounded patch only counts the rays through it).
fn is_structural(pl: &Plane, all: &[DVec3], o: &PlanarOptions, crosses_at: impl Fn(DVec3) -> bool) -> bool {
    let tol = |x: DVec3| o.abs_tol + o.rel_tol * x.length();
    let (mut crossing, mut behind) = (0usize, 0usize);
    for x in all {
        if pl.n.dot(*x) > 0.0 && crosses_at(*x * (pl.dist / pl.n.dot(*x))) {
            crossing += 1;
            // Beyond the plane, measured across it (robust at grazing
            // rays), with room for the fit's own error.
            behind += (pl.n.dot(*x) - pl.dist > 3.0 * tol(*x)) as usize;
        }
    }
    log::trace!("plane n {:.3?} dist {:.2}: {behind} of {crossing} crossing points behind", pl.n, pl.dist);
    (behind as f64) <= o.max_behind * crossing as f64
}

/// How far a view's own plane reaches beyond its inliers, metres: as far as
/// a shared plane's (`SharedPlaneOptions::margin`).
const OWN_MARGIN: f64 = 0.3;

/// Sequential RANSAC for planes on `all` (camera frame), keeping the
/// structural ones, each with the patch its inliers span (camera frame).
fn structural_planes(all: &[DVec3], o: &PlanarOptions) -> Vec<(Plane, PlanePatch)> {
    let stride = all.len().div_ceil(o.max_points.max(1)).max(1);
    let pts: Vec<DVec3> = all.iter().step_by(stride).copied().collect();
    let tol: Vec<f64> = pts.iter().map(|x| o.abs_tol + o.rel_tol * x.length()).collect();
    let need = o.min_inliers.max((o.min_share * pts.len() as f64).ceil() as usize);
    sequential_ransac(&pts, &tol, o.up, need, Frame::Camera, o)
        .into_iter()
        .filter(|f| f.spread >= o.min_spread && is_structural(&f.plane, all, o, |_| true))
        .map(|f| (f.plane, patch_of(f.plane.n, f.plane.dist, f.inliers.iter().map(|&i| pts[i]), o.up, OWN_MARGIN)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DMat3;

    /// A camera in a 4 x 2.5 x 5 m box: depth along each bearing.
    fn box_depth(w: u32, h: u32, c: DVec3) -> Vec<f32> {
        let erp = Erp::new(w, h);
        let (lo, hi) = (DVec3::new(-2.0, -1.5, -2.0), DVec3::new(2.0, 1.0, 3.0));
        (0..w * h)
            .map(|p| {
                let d = erp.pixel_center_bearing(p % w, p / w);
                let mut t = f64::INFINITY;
                for a in 0..3 {
                    if d[a].abs() > 1e-12 {
                        let wall = if d[a] > 0.0 { hi[a] } else { lo[a] };
                        t = t.min((wall - c[a]) / d[a]);
                    }
                }
                t as f32
            })
            .collect()
    }

    #[test]
    fn a_box_room_is_completed_from_its_edges() {
        let (w, h) = (256u32, 128u32);
        let c = DVec3::new(0.3, 0.1, -0.2);
        let truth = box_depth(w, h, c);
        // Keep only pixels near the room's edges: where two walls meet, a
        // bearing's two nearest walls are almost equally far.
        let erp = Erp::new(w, h);
        let mut depth: Vec<f32> = (0..w * h)
            .map(|p| {
                let d = erp.pixel_center_bearing(p % w, p / w);
                let (lo, hi) = (DVec3::new(-2.0, -1.5, -2.0), DVec3::new(2.0, 1.0, 3.0));
                let mut ts: Vec<f64> =
                    (0..3).filter(|&a| d[a].abs() > 1e-12).map(|a| ((if d[a] > 0.0 { hi[a] } else { lo[a] }) - c[a]) / d[a]).collect();
                ts.sort_by(|a, b| a.total_cmp(b));
                let edge = ts.len() > 1 && ts[1] - ts[0] < 0.05 * ts[0];
                if edge {
                    truth[p as usize]
                } else {
                    0.0
                }
            })
            .collect();
        let before = depth.iter().filter(|d| **d > 0.0).count();
        assert!(before > 100 && before < (w * h / 4) as usize, "{before} edge pixels");
        let mut normals = vec![[0.0f32; 3]; (w * h) as usize];
        let pose = Pose::from_center(DMat3::IDENTITY, c);
        let fillable = vec![true; (w * h) as usize];
        let n = complete(&mut depth, &mut normals, w, h, &pose, &fillable, &[], &PlanarOptions::default());
        assert!(n as f64 > 0.9 * ((w * h) as usize - before) as f64, "filled {n} of {}", (w * h) as usize - before);
        let close = depth.iter().zip(&truth).filter(|(d, t)| **d > 0.0 && (**d - **t).abs() < 0.02 * **t).count();
        let empty = depth.iter().filter(|d| **d == 0.0).count();
        assert!(close as f64 > 0.97 * (w * h) as f64, "{close} pixels within 2%, {empty} empty");
        // Normals are axis-aligned.
        for (p, v) in normals.iter().enumerate() {
            if glam::Vec3::from(*v).length() > 0.5 {
                let m = v.iter().map(|x| x.abs()).fold(0.0, f32::max);
                assert!(m > 0.99, "pixel {p}: {v:?}");
            }
        }
    }

    /// Stereo found only a strip of one wall: its plane fills the strip and
    /// a margin round it, not the rest of the wall, nor the floor and
    /// ceiling where an unbounded wall plane would stand in for them.
    #[test]
    fn a_views_own_plane_fills_only_as_far_as_its_points_reach() {
        let (w, h) = (256u32, 128u32);
        let c = DVec3::new(0.3, 0.1, -0.2);
        let truth = box_depth(w, h, c);
        let erp = Erp::new(w, h);
        let hit = |p: u32| c + truth[p as usize] as f64 * erp.pixel_center_bearing(p % w, p / w);
        let on_wall = |x: DVec3| (x.x - 2.0).abs() < 1e-4;
        let mut depth: Vec<f32> =
            (0..w * h).map(|p| if on_wall(hit(p)) && hit(p).z.abs() < 0.5 { truth[p as usize] } else { 0.0 }).collect();
        let strip = depth.iter().filter(|d| **d > 0.0).count();
        let far_wall: Vec<u32> = (0..w * h).filter(|&p| on_wall(hit(p)) && hit(p).z > 1.2).collect();
        assert!(strip > 200 && far_wall.len() > 200, "{strip} strip pixels, {} far on the wall", far_wall.len());
        let mut normals = vec![[0.0f32; 3]; (w * h) as usize];
        let pose = Pose::from_center(DMat3::IDENTITY, c);
        let n = complete(&mut depth, &mut normals, w, h, &pose, &vec![true; (w * h) as usize], &[], &PlanarOptions::default());
        assert!(n > 0, "the strip's plane filled nothing");
        let filled: Vec<u32> = (0..w * h).filter(|&p| depth[p as usize] > 0.0).collect();
        // Each fill on the wall's plane, within the strip and the margin (past
        // the wall's edges by at most the margin); on the wall itself, right.
        for &p in &filled {
            let x = c + depth[p as usize] as f64 * erp.pixel_center_bearing(p % w, p / w);
            let reach = OWN_MARGIN + 0.05;
            assert!(on_wall(x) && x.z.abs() < 0.5 + reach && x.y > -1.5 - reach && x.y < 1.0 + reach, "pixel {p} filled at {x}");
            if on_wall(hit(p)) {
                assert!(
                    (depth[p as usize] - truth[p as usize]).abs() < 1e-3 * truth[p as usize],
                    "pixel {p}: {} for {}",
                    depth[p as usize],
                    truth[p as usize]
                );
            }
        }
        assert!(far_wall.iter().all(|&p| depth[p as usize] == 0.0), "the wall filled beyond its points' reach");
    }

    #[test]
    fn the_world_vertical_is_the_cameras_mean_within_the_tilt_allowed() {
        let o = PlanarOptions::default();
        let tilted = |deg: f64| Pose::from_center(DMat3::from_rotation_x(deg.to_radians()), DVec3::ZERO);
        let up = world_up(&[tilted(2.0), tilted(-2.0)], &o).expect("within 5 degrees");
        // The world's vertical from camera -y: R^T (0, -1, 0), averaged.
        assert!((up - DVec3::NEG_Y).length() < 1e-9, "{up}");
        let one = world_up(&[tilted(2.0)], &o).expect("one camera");
        assert!((one.angle_between(DVec3::NEG_Y).to_degrees() - 2.0).abs() < 1e-9, "{one}");
        assert!(world_up(&[tilted(2.0), tilted(-9.0)], &o).is_none(), "cameras 11 degrees apart");
        assert!(world_up(&[tilted(0.0)], &PlanarOptions { up: None, ..o }).is_none());
    }

    /// Whether the ray of pixel `p` from `c` ends on the floor of `box_depth`'s room.
    fn on_floor(w: u32, h: u32, c: DVec3, p: u32, depth: f32) -> bool {
        let d = Erp::new(w, h).pixel_center_bearing(p % w, p / w);
        d.y > 1e-9 && ((1.0 - c.y) / d.y - depth as f64).abs() < 1e-4
    }

    /// View 1 sees the whole box, view 2 all but its floor: its own points
    /// say nothing of the floor, the shared planes do.
    #[test]
    fn a_floor_one_view_does_not_see_is_taken_from_the_others() {
        let (w, h) = (128u32, 64u32);
        let centres = [DVec3::new(0.3, 0.1, -0.2), DVec3::new(-0.8, -0.1, 1.5)];
        let poses: Vec<Pose> = centres.iter().map(|c| Pose::from_center(DMat3::IDENTITY, *c)).collect();
        let full = box_depth(w, h, centres[0]);
        let truth2 = box_depth(w, h, centres[1]);
        let floor: Vec<bool> = (0..w * h).map(|p| on_floor(w, h, centres[1], p, truth2[p as usize])).collect();
        assert!(floor.iter().filter(|f| **f).count() > (w * h / 4) as usize);
        let walls: Vec<f32> = truth2.iter().zip(&floor).map(|(d, f)| if *f { 0.0 } else { *d }).collect();
        let o = PlanarOptions::default();
        let normals: Vec<Vec<[f32; 3]>> =
            [&full, &walls].iter().zip(&poses).map(|(d, p)| crate::geometry::mvs::normals_from_depth(d, w, h, p, 0.05)).collect();
        let shared = global_planes(&[&full, &walls], &[&normals[0], &normals[1]], &poses, w, h, &o);
        assert!(!shared.is_empty() && shared.len() <= o.shared.unwrap().max_planes, "{} shared planes", shared.len());
        // Each on a face of the box (not a slice through the walls), facing the cameras.
        let (lo, hi) = (DVec3::new(-2.0, -1.5, -2.0), DVec3::new(2.0, 1.0, 3.0));
        for q in &shared {
            let axis = (0..3).find(|&a| q.n[a].abs() > 0.999).unwrap_or_else(|| panic!("not axis-aligned: {q:?}"));
            let at = q.n[axis].signum() * q.dist;
            assert!((at - lo[axis]).abs() < 0.01 || (at - hi[axis]).abs() < 0.01, "{q:?} on no face");
            for c in &centres {
                assert!(q.n.dot(*c) > q.dist, "camera {c} behind {q:?}");
            }
        }
        let floor_close = |shared: &[PlanePatch]| {
            let mut depth = walls.clone();
            let mut normals = vec![[0.0f32; 3]; (w * h) as usize];
            let fillable = vec![true; (w * h) as usize];
            complete(&mut depth, &mut normals, w, h, &poses[1], &fillable, shared, &o);
            let on: Vec<usize> = (0..(w * h) as usize).filter(|&p| floor[p]).collect();
            on.iter().filter(|&&p| (depth[p] - truth2[p]).abs() < 0.02 * truth2[p]).count() as f64 / on.len() as f64
        };
        let (alone, together) = (floor_close(&[]), floor_close(&shared));
        assert!(together > 0.97, "with the shared planes {together:.3} of the floor within 2%");
        assert!(alone < 0.5, "alone {alone:.3}: the test no longer needs the shared planes");
    }

    #[test]
    fn a_camera_behind_a_shared_plane_does_not_use_it() {
        // The face at x = 1 seen from x < 1 (normal towards -x).
        let patch = PlanePatch { n: DVec3::NEG_X, dist: -1.0, axes: [DVec3::Y, DVec3::Z], lo: [-5.0; 2], hi: [5.0; 2] };
        let front = Pose::from_center(DMat3::IDENTITY, DVec3::new(0.2, 0.0, 0.0));
        let back = Pose::from_center(DMat3::IDENTITY, DVec3::new(1.1, 0.0, 0.0));
        let pl = patch.in_camera(&front).expect("seen from the front");
        assert!((pl.dist - 0.8).abs() < 1e-12 && (pl.n - DVec3::X).length() < 1e-12, "{pl:?}");
        assert!(patch.in_camera(&back).is_none());
        assert!(patch.contains(DVec3::new(1.0, 4.9, -4.9)) && !patch.contains(DVec3::new(1.0, 5.1, 0.0)));
    }

    #[test]
    fn no_points_no_shared_planes() {
        let poses = [Pose::IDENTITY];
        let empty = vec![0.0f32; 32 * 16];
        let none = vec![[0.0f32; 3]; 32 * 16];
        assert!(global_planes(&[&empty], &[&none], &poses, 32, 16, &PlanarOptions::default()).is_empty());
        assert!(global_planes(&[], &[], &[], 32, 16, &PlanarOptions::default()).is_empty());
    }

    #[test]
    fn a_region_without_a_plane_stays_empty() {
        let (w, h) = (64u32, 32u32);
        let mut rng = rand_pcg::Pcg64::seed_from_u64(3);
        // Random depths on the border: nothing planar.
        let mut depth: Vec<f32> = (0..w * h).map(|p| if p % 7 == 0 { rng.random_range(1.0..5.0) } else { 0.0 }).collect();
        for d in &mut depth[(w * 8) as usize..(w * 24) as usize] {
            *d = 0.0;
        }
        for c in 0..w as usize {
            depth[8 * w as usize + c] = rng.random_range(1.0..5.0);
            depth[23 * w as usize + c] = rng.random_range(1.0..5.0);
        }
        let mut normals = vec![[0.0f32; 3]; (w * h) as usize];
        let pose = Pose::from_center(DMat3::IDENTITY, DVec3::ZERO);
        let fillable = vec![true; (w * h) as usize];
        let before = depth.clone();
        complete(&mut depth, &mut normals, w, h, &pose, &fillable, &[], &PlanarOptions::default());
        // The band between rows 9 and 22 is bordered by random depths only.
        let band = (9 * w as usize)..(22 * w as usize);
        let filled = band.clone().filter(|&p| before[p] == 0.0 && depth[p] > 0.0).count();
        assert!(filled < band.len() / 10, "{filled} filled");
    }

    /// Points on the four walls of a box room around the origin (normals
    /// facing in, as stereo gives them), a shelf's front 1 m from one wall,
    /// and clutter with random normals; `turn` rotates every wall normal
    /// about the vertical by a random angle of its own (not Manhattan).
    fn room_points(turn: bool) -> (Vec<DVec3>, Vec<DVec3>) {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(5);
        let (mut pts, mut normals) = (vec![], vec![]);
        // (inward normal, offset n . x): walls at x = +-2, z = -2 and z = 3.
        let walls = [(DVec3::NEG_X, -2.0), (DVec3::X, -2.0), (DVec3::Z, -2.0), (DVec3::NEG_Z, -3.0)];
        for (n, dist) in walls {
            let along = n.cross(DVec3::NEG_Y);
            for _ in 0..200 {
                let x = n * dist
                    + along * rng.random_range(-1.9..1.9)
                    + DVec3::Y * rng.random_range(-1.4..0.9)
                    + n * rng.random_range(-0.005..0.005);
                let m = if turn { DMat3::from_rotation_y(rng.random_range(0.3..1.2)) * n } else { n };
                pts.push(x);
                normals.push(m);
            }
        }
        for _ in 0..60 {
            pts.push(DVec3::new(rng.random_range(-1.0..1.0), rng.random_range(0.0..0.9), 2.0));
            normals.push(if turn { DVec3::new(0.6, 0.0, -0.8) } else { DVec3::NEG_Z });
        }
        for _ in 0..400 {
            pts.push(DVec3::new(rng.random_range(-1.9..1.9), rng.random_range(-1.4..0.9), rng.random_range(-1.9..2.9)));
            let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            normals.push(DVec3::new(a.cos(), 0.0, a.sin()));
        }
        (pts, normals)
    }

    fn find_walls(turn: bool) -> Vec<PlanePatch> {
        let (pts, normals) = room_points(turn);
        let eyes = vec![DVec3::ZERO; pts.len()];
        let tol: Vec<f64> = pts.iter().map(|x| 0.01 + 0.01 * x.length()).collect();
        // The strongest wall, as the RANSAC would have found it.
        let first = patch_of(DVec3::NEG_X, -2.0, pts[..200].iter().copied(), Some(DVec3::NEG_Y), 0.3);
        manhattan_walls(&pts, &tol, &eyes, &normals, DVec3::NEG_Y, &[first], &PlanarOptions::default())
    }

    #[test]
    fn manhattan_walls_are_found_from_few_points_each() {
        let walls = find_walls(false);
        let expect = [(DVec3::X, -2.0), (DVec3::Z, -2.0), (DVec3::NEG_Z, -3.0), (DVec3::NEG_Z, -2.0)];
        for (n, dist) in expect {
            assert!(
                walls.iter().any(|w| w.n.dot(n) > 0.999 && (w.dist - dist).abs() < 0.01),
                "no wall n {n} dist {dist} among {:?}",
                walls.iter().map(|w| (w.n, w.dist)).collect::<Vec<_>>()
            );
        }
        // Not the wall it was given again, nor a wall from the clutter.
        assert_eq!(walls.len(), expect.len(), "{:?}", walls.iter().map(|w| (w.n, w.dist)).collect::<Vec<_>>());
        // The shelf's front reaches only a little beyond its points.
        let shelf = walls.iter().find(|w| w.n.dot(DVec3::NEG_Z) > 0.999 && (w.dist + 2.0).abs() < 0.01).unwrap();
        assert!(!shelf.contains(DVec3::new(0.0, -1.0, 2.0)), "the shelf's patch covers the wall above it");
        assert!(shelf.contains(DVec3::new(0.0, 0.5, 2.0)));
    }

    #[test]
    fn no_manhattan_walls_when_the_normals_do_not_follow_the_axes() {
        assert!(find_walls(true).is_empty());
    }
}
