//! From a spec to geometry: rooms with inward-facing walls cut by doorways
//! (with jambs through the wall's thickness), floors and ceilings, furniture
//! boxes and shelves, rugs, framed pictures, ceiling lamps and point lights.
//!
//! World frame: x and z span the floor plan, y points down (as in the
//! camera frame), the floor is y = 0 and the ceiling y = -ceiling_height.

use super::materials::{self as mat, Material};
use super::spec::SceneSpec;
use crate::scene::Tri;
use anyhow::{bail, Result};
use glam::{Vec2, Vec3};
use rand::{Rng, SeedableRng};

/// A point light: position and RGB intensity (radiant intensity, W/sr-like units).
#[derive(Clone, Copy, Debug)]
pub struct Light {
    pub pos: Vec3,
    pub intensity: Vec3,
}

#[derive(Clone, Debug)]
pub struct Room {
    pub name: String,
    pub min: Vec2,
    pub max: Vec2,
    /// Footprints (min, max) of things cameras must keep clear of.
    pub obstacles: Vec<(Vec2, Vec2)>,
}

impl Room {
    pub fn area(&self) -> f32 {
        let s = self.max - self.min;
        s.x * s.y
    }
}

#[derive(Clone, Debug)]
pub struct Door {
    pub a: usize,
    pub b: usize,
    /// Centre of the opening on the floor, in the middle of the wall.
    pub center: Vec3,
    pub width: f32,
    pub height: f32,
}

#[derive(Clone, Debug, Default)]
pub struct Layout {
    pub tris: Vec<Tri>,
    pub materials: Vec<Material>,
    pub lights: Vec<Light>,
    pub rooms: Vec<Room>,
    pub doors: Vec<Door>,
    pub ceiling_height: f32,
}

/// An opening in a wall: `[u0, u1]` along the wall, up to `height`.
#[derive(Clone, Copy, Debug)]
struct Opening {
    u0: f32,
    u1: f32,
    height: f32,
}

impl Layout {
    fn material(&mut self, m: Material) -> u32 {
        self.materials.push(m);
        self.materials.len() as u32 - 1
    }

    fn quad(&mut self, a: Vec3, b: Vec3, c: Vec3, d: Vec3, material: u32) {
        self.tris.push(Tri { v: [a, b, c], material });
        self.tris.push(Tri { v: [a, c, d], material });
    }

    /// An axis-aligned box from `lo` to `hi` (y down: `lo.y` is the top), without its bottom.
    fn boxed(&mut self, lo: Vec3, hi: Vec3, material: u32, top_material: u32) {
        let p = |x: f32, y: f32, z: f32| Vec3::new(x, y, z);
        let (x0, y0, z0, x1, y1, z1) = (lo.x, lo.y, lo.z, hi.x, hi.y, hi.z);
        self.quad(p(x0, y0, z0), p(x1, y0, z0), p(x1, y0, z1), p(x0, y0, z1), top_material);
        self.quad(p(x0, y0, z0), p(x0, y1, z0), p(x1, y1, z0), p(x1, y0, z0), material);
        self.quad(p(x0, y0, z1), p(x1, y0, z1), p(x1, y1, z1), p(x0, y1, z1), material);
        self.quad(p(x0, y0, z0), p(x0, y0, z1), p(x0, y1, z1), p(x0, y1, z0), material);
        self.quad(p(x1, y0, z0), p(x1, y1, z0), p(x1, y1, z1), p(x1, y0, z1), material);
    }

    /// A wall in a vertical plane from `start` to `end` (floor points), up to
    /// `top` (negative y), with openings cut out.
    fn wall(&mut self, start: Vec3, end: Vec3, top: f32, openings: &mut [Opening], material: u32) {
        let len = (end - start).length();
        let dir = (end - start) / len;
        let at = |u: f32, y: f32| Vec3::new(start.x + dir.x * u, y, start.z + dir.z * u);
        openings.sort_by(|a, b| a.u0.total_cmp(&b.u0));
        let mut u = 0.0;
        for o in openings.iter() {
            if o.u0 > u {
                self.quad(at(u, 0.0), at(o.u0, 0.0), at(o.u0, top), at(u, top), material);
            }
            self.quad(at(o.u0, -o.height), at(o.u1, -o.height), at(o.u1, top), at(o.u0, top), material);
            u = o.u1;
        }
        if u < len {
            self.quad(at(u, 0.0), at(len, 0.0), at(len, top), at(u, top), material);
        }
    }
}

const WALL_TONES: [[f32; 3]; 5] = [[0.86, 0.85, 0.81], [0.82, 0.84, 0.86], [0.88, 0.83, 0.76], [0.80, 0.82, 0.78], [0.9, 0.9, 0.88]];

/// Find where two rooms face each other across a wall: the axis the wall is
/// normal to (0 = x, 1 = z), the two wall coordinates, and the overlap.
fn shared_wall(a: &Room, b: &Room) -> Option<(usize, f32, f32, f32, f32)> {
    for axis in 0..2 {
        let other = 1 - axis;
        let (lo, hi) = if a.max[axis] <= b.min[axis] {
            (a, b)
        } else if b.max[axis] <= a.min[axis] {
            (b, a)
        } else {
            continue;
        };
        let gap = hi.min[axis] - lo.max[axis];
        if !(0.02..=0.5).contains(&gap) {
            continue;
        }
        let o0 = a.min[other].max(b.min[other]);
        let o1 = a.max[other].min(b.max[other]);
        if o1 - o0 > 0.0 {
            return Some((axis, lo.max[axis], hi.min[axis], o0, o1));
        }
    }
    None
}

pub fn build(spec: &SceneSpec) -> Result<Layout> {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(spec.seed);
    let h = spec.ceiling_height;
    let mut lay = Layout { ceiling_height: h, ..Default::default() };
    lay.rooms = spec
        .rooms
        .iter()
        .map(|r| Room { name: r.name.clone(), min: Vec2::from(r.min), max: Vec2::from(r.min) + Vec2::from(r.size), obstacles: vec![] })
        .collect();
    for (i, a) in lay.rooms.iter().enumerate() {
        for b in &lay.rooms[i + 1..] {
            let overlap = (a.min.cmplt(b.max) & b.min.cmplt(a.max)).all();
            if overlap {
                bail!("rooms {:?} and {:?} overlap; rooms must be separated by a wall (0.02 to 0.5 m gap)", a.name, b.name);
            }
        }
    }

    // Doors: openings in both rooms' walls, keyed by (room, wall side).
    let mut openings: Vec<Vec<(usize, Opening)>> = vec![vec![]; lay.rooms.len()];
    for d in &spec.doors {
        let ia = lay.rooms.iter().position(|r| r.name == d.a).unwrap();
        let ib = lay.rooms.iter().position(|r| r.name == d.b).unwrap();
        let Some((axis, w0, w1, o0, o1)) = shared_wall(&lay.rooms[ia], &lay.rooms[ib]) else {
            bail!("door {:?} - {:?}: the rooms do not face each other across a wall (0.02 to 0.5 m apart)", d.a, d.b);
        };
        if o1 - o0 < d.width + 0.2 {
            bail!("door {:?} - {:?}: the shared wall is {:.2} m long, too short for a {:.2} m door", d.a, d.b, o1 - o0, d.width);
        }
        let c = (o0 + 0.1 + d.width / 2.0 + d.at.clamp(0.0, 1.0) * (o1 - o0 - 0.2 - d.width)).clamp(o0, o1);
        let (c0, c1) = (c - d.width / 2.0, c + d.width / 2.0);
        // Wall sides: 0 = -x, 1 = +x, 2 = -z, 3 = +z of each room.
        for &ri in &[ia, ib] {
            let r = &lay.rooms[ri];
            let side = if axis == 0 {
                if (r.max.x - w0).abs() < 1e-4 {
                    1
                } else {
                    0
                }
            } else if (r.max.y - w0).abs() < 1e-4 {
                3
            } else {
                2
            };
            let origin = if axis == 0 { r.min.y } else { r.min.x };
            openings[ri].push((side, Opening { u0: c0 - origin, u1: c1 - origin, height: d.height }));
        }
        // Jambs through the wall thickness.
        let jamb = lay.material(Material::new(
            mat::PLAIN,
            [0.78, 0.77, 0.74],
            [0.0; 3],
            0.5,
            spec.materials.wall_noise,
            900 + lay.doors.len() as u32,
        ));
        let p = |t: f32, u: f32, y: f32| {
            if axis == 0 {
                Vec3::new(t, y, u)
            } else {
                Vec3::new(u, y, t)
            }
        };
        let dh = -d.height;
        lay.quad(p(w0, c0, 0.0), p(w1, c0, 0.0), p(w1, c0, dh), p(w0, c0, dh), jamb);
        lay.quad(p(w0, c1, 0.0), p(w0, c1, dh), p(w1, c1, dh), p(w1, c1, 0.0), jamb);
        lay.quad(p(w0, c0, dh), p(w1, c0, dh), p(w1, c1, dh), p(w0, c1, dh), jamb);
        lay.quad(p(w0, c0, 0.0), p(w0, c1, 0.0), p(w1, c1, 0.0), p(w1, c0, 0.0), jamb);
        let center = p(0.5 * (w0 + w1), c, 0.0);
        lay.doors.push(Door { a: ia, b: ib, center, width: d.width, height: d.height });
    }

    for ri in 0..lay.rooms.len() {
        let (min, max) = (lay.rooms[ri].min, lay.rooms[ri].max);
        let tone = WALL_TONES[ri % WALL_TONES.len()];
        let seed = 100 * ri as u32;
        let wall = lay.material(Material::new(mat::PLAIN, tone, [0.0; 3], 0.6, spec.materials.wall_noise, seed + 1));
        let ceiling = lay.material(Material::new(mat::PLAIN, [0.92, 0.92, 0.9], [0.0; 3], 0.8, spec.materials.wall_noise * 0.5, seed + 2));
        let floor_kind = spec.materials.floors.get(ri % spec.materials.floors.len().max(1)).map(String::as_str).unwrap_or("wood");
        let floor = match floor_kind {
            "tiles" => {
                Material::new(mat::TILES, [0.72, 0.70, 0.66], [0.35, 0.34, 0.32], 0.5, 0.06, seed + 3).glossy(spec.materials.gloss, 40.0)
            }
            "plain" => Material::new(mat::PLAIN, [0.45, 0.47, 0.5], [0.0; 3], 0.4, 0.08, seed + 3),
            "wood" => Material::new(mat::WOOD, [0.55, 0.38, 0.22], [0.36, 0.22, 0.12], 0.16, 0.2, seed + 3),
            other => {
                bail!("materials.floors: unknown floor kind {other:?} (use wood, tiles or plain)")
            }
        };
        let floor = lay.material(floor);
        let fp = |x: f32, z: f32| Vec3::new(x, 0.0, z);
        let cp = |x: f32, z: f32| Vec3::new(x, -h, z);
        lay.quad(fp(min.x, min.y), fp(min.x, max.y), fp(max.x, max.y), fp(max.x, min.y), floor);
        lay.quad(cp(min.x, min.y), cp(max.x, min.y), cp(max.x, max.y), cp(min.x, max.y), ceiling);
        let side_openings = |s: usize| openings[ri].iter().filter(|(side, _)| *side == s).map(|(_, o)| *o).collect::<Vec<_>>();
        let mut o = [side_openings(0), side_openings(1), side_openings(2), side_openings(3)];
        lay.wall(fp(min.x, min.y), fp(min.x, max.y), -h, &mut o[0], wall);
        lay.wall(fp(max.x, min.y), fp(max.x, max.y), -h, &mut o[1], wall);
        lay.wall(fp(min.x, min.y), fp(max.x, min.y), -h, &mut o[2], wall);
        lay.wall(fp(min.x, max.y), fp(max.x, max.y), -h, &mut o[3], wall);

        // Ceiling lamps, one per ~3.5 m of the room's long side, each with a
        // point light just below it.
        let size = max - min;
        let long_x = size.x >= size.y;
        let n_lamps = ((size.x.max(size.y) / 3.5).round() as usize).max(1);
        let lamp = lay.material(Material::new(mat::EMISSIVE, [4.0, 3.8, 3.3], [0.0; 3], 1.0, 0.0, 0));
        let power = (2.2 + 0.12 * lay.rooms[ri].area()) / (n_lamps as f32).sqrt();
        for k in 0..n_lamps {
            let f = (k as f32 + 0.5) / n_lamps as f32;
            let c = if long_x {
                Vec2::new(min.x + f * size.x, 0.5 * (min.y + max.y))
            } else {
                Vec2::new(0.5 * (min.x + max.x), min.y + f * size.y)
            };
            lay.boxed(Vec3::new(c.x - 0.2, -h, c.y - 0.2), Vec3::new(c.x + 0.2, -h + 0.06, c.y + 0.2), lamp, lamp);
            lay.lights.push(Light { pos: Vec3::new(c.x, -h + 0.2, c.y), intensity: Vec3::new(1.0, 0.95, 0.85) * power });
        }

        let furnished = spec.rooms[ri].furnished.unwrap_or(!lay.rooms[ri].name.starts_with("corridor"));
        let doors_here: Vec<Vec2> =
            lay.doors.iter().filter(|d| d.a == ri || d.b == ri).map(|d| Vec2::new(d.center.x, d.center.z)).collect();
        if furnished {
            furnish(&mut lay, ri, spec, &doors_here, &mut rng);
        }
        let pictures = spec.materials.pictures_per_room;
        for k in 0..pictures {
            picture(&mut lay, ri, &o, k, &mut rng);
        }
    }
    Ok(lay)
}

fn overlaps(a: (Vec2, Vec2), b: (Vec2, Vec2), margin: f32) -> bool {
    a.0.x < b.1.x + margin && b.0.x < a.1.x + margin && a.0.y < b.1.y + margin && b.0.y < a.1.y + margin
}

fn furnish(lay: &mut Layout, ri: usize, spec: &SceneSpec, doors: &[Vec2], rng: &mut impl Rng) {
    let room = lay.rooms[ri].clone();
    let area = room.area();
    let seed = 100 * ri as u32 + 50;
    let wood = lay.material(Material::new(mat::WOOD, [0.5, 0.33, 0.2], [0.3, 0.18, 0.1], 0.12, 0.2, seed));
    let fabric = lay.material(Material::new(mat::PLAIN, [0.25 + 0.3 * rng.random::<f32>(), 0.3, 0.45], [0.0; 3], 0.1, 0.25, seed + 1));
    let glossy_top =
        lay.material(Material::new(mat::PLAIN, [0.15, 0.14, 0.13], [0.0; 3], 0.3, 0.05, seed + 2).glossy(spec.materials.gloss * 1.6, 80.0));
    let white = lay.material(Material::new(mat::PLAIN, [0.85, 0.85, 0.83], [0.0; 3], 0.3, 0.04, seed + 3));
    let count = (area * spec.furniture_density).round() as usize;
    let blocked = |fp: (Vec2, Vec2), obstacles: &[(Vec2, Vec2)]| {
        obstacles.iter().any(|o| overlaps(fp, *o, 0.15)) || doors.iter().any(|d| overlaps(fp, (*d, *d), 1.1))
    };
    for k in 0..count {
        for _try in 0..40 {
            // Kinds: shelf against a wall, table (glossy top), sofa, cabinet.
            let kind = k % 4;
            let (sx, sz, height) = match kind {
                0 => (rng.random_range(0.8..1.3), rng.random_range(0.3..0.42), rng.random_range(1.6..2.0)),
                1 => (rng.random_range(0.9..1.5), rng.random_range(0.7..0.95), rng.random_range(0.72..0.78)),
                2 => (rng.random_range(1.5..2.1), rng.random_range(0.8..0.95), rng.random_range(0.6..0.85)),
                _ => (rng.random_range(0.5..0.9), rng.random_range(0.4..0.6), rng.random_range(0.8..1.1)),
            };
            let (sx, sz) = if rng.random::<bool>() { (sx, sz) } else { (sz, sx) };
            let lo = if kind == 0 {
                // Flush with one of the four walls.
                match rng.random_range(0..4) {
                    0 => Vec2::new(room.min.x + 0.02, rng.random_range(room.min.y..(room.max.y - sz).max(room.min.y + 0.01))),
                    1 => Vec2::new(room.max.x - 0.02 - sx, rng.random_range(room.min.y..(room.max.y - sz).max(room.min.y + 0.01))),
                    2 => Vec2::new(rng.random_range(room.min.x..(room.max.x - sx).max(room.min.x + 0.01)), room.min.y + 0.02),
                    _ => Vec2::new(rng.random_range(room.min.x..(room.max.x - sx).max(room.min.x + 0.01)), room.max.y - 0.02 - sz),
                }
            } else {
                let xr = (room.min.x + 0.3)..(room.max.x - 0.3 - sx).max(room.min.x + 0.31);
                let zr = (room.min.y + 0.3)..(room.max.y - 0.3 - sz).max(room.min.y + 0.31);
                Vec2::new(rng.random_range(xr), rng.random_range(zr))
            };
            let fp = (lo, lo + Vec2::new(sx, sz));
            if fp.0.x < room.min.x || fp.1.x > room.max.x || fp.0.y < room.min.y || fp.1.y > room.max.y {
                continue;
            }
            if blocked(fp, &lay.rooms[ri].obstacles) {
                continue;
            }
            let (body, top) = match kind {
                0 => (wood, wood),
                1 => (wood, glossy_top),
                2 => (fabric, fabric),
                _ => (white, white),
            };
            lay.boxed(Vec3::new(fp.0.x, -height, fp.0.y), Vec3::new(fp.1.x, 0.0, fp.1.y), body, top);
            lay.rooms[ri].obstacles.push(fp);
            break;
        }
    }
    if area >= spec.materials.rug_min_area {
        let rug = lay.material(Material::new(mat::RUG, [0.55, 0.12, 0.1], [0.12, 0.16, 0.35], 0.8, 0.0, seed + 4));
        let s = room.max - room.min;
        let c = 0.5 * (room.min + room.max) + Vec2::new(rng.random_range(-0.1..0.1) * s.x, rng.random_range(-0.1..0.1) * s.y);
        let half = s * rng.random_range(0.2..0.3);
        lay.boxed(Vec3::new(c.x - half.x, -0.008, c.y - half.y), Vec3::new(c.x + half.x, 0.0, c.y + half.y), rug, rug);
    }
}

/// A framed picture on a wall side without doors where it would go.
fn picture(lay: &mut Layout, ri: usize, openings: &[Vec<Opening>; 4], k: u32, rng: &mut impl Rng) {
    let room = lay.rooms[ri].clone();
    let frame = lay.material(Material::new(mat::WOOD, [0.2, 0.13, 0.08], [0.1, 0.06, 0.03], 0.05, 0.1, 700 + ri as u32));
    let art = lay.material(Material::new(mat::PICTURE, [0.5, 0.45, 0.4], [0.0; 3], 0.35, 0.0, 1000 + 10 * ri as u32 + k));
    for _try in 0..20 {
        let side = rng.random_range(0..4usize);
        let len = if side < 2 { room.max.y - room.min.y } else { room.max.x - room.min.x };
        let (w, ht) = (rng.random_range(0.5..1.0f32).min(len - 0.6), rng.random_range(0.4..0.7f32));
        if w < 0.3 {
            continue;
        }
        let u0 = rng.random_range(0.3..(len - 0.3 - w).max(0.31));
        if openings[side].iter().any(|o| u0 < o.u1 + 0.2 && o.u0 < u0 + w + 0.2) {
            continue;
        }
        let (y0, y1) = (-1.5 - ht / 2.0, -1.5 + ht / 2.0);
        let depth = 0.03;
        let (lo, hi, face_lo, face_hi) = match side {
            0 => {
                let (z0, x0) = (room.min.y + u0, room.min.x);
                (
                    Vec3::new(x0, y0, z0),
                    Vec3::new(x0 + depth, y1, z0 + w),
                    Vec3::new(x0 + depth + 0.002, y0 + 0.04, z0 + 0.04),
                    Vec3::new(x0 + depth + 0.002, y1 - 0.04, z0 + w - 0.04),
                )
            }
            1 => {
                let (z0, x0) = (room.min.y + u0, room.max.x);
                (
                    Vec3::new(x0 - depth, y0, z0),
                    Vec3::new(x0, y1, z0 + w),
                    Vec3::new(x0 - depth - 0.002, y0 + 0.04, z0 + 0.04),
                    Vec3::new(x0 - depth - 0.002, y1 - 0.04, z0 + w - 0.04),
                )
            }
            2 => {
                let (x0, z0) = (room.min.x + u0, room.min.y);
                (
                    Vec3::new(x0, y0, z0),
                    Vec3::new(x0 + w, y1, z0 + depth),
                    Vec3::new(x0 + 0.04, y0 + 0.04, z0 + depth + 0.002),
                    Vec3::new(x0 + w - 0.04, y1 - 0.04, z0 + depth + 0.002),
                )
            }
            _ => {
                let (x0, z0) = (room.min.x + u0, room.max.y);
                (
                    Vec3::new(x0, y0, z0 - depth),
                    Vec3::new(x0 + w, y1, z0),
                    Vec3::new(x0 + 0.04, y0 + 0.04, z0 - depth - 0.002),
                    Vec3::new(x0 + w - 0.04, y1 - 0.04, z0 - depth - 0.002),
                )
            }
        };
        lay.boxed(lo, hi, frame, frame);
        // The canvas: a flat quad just in front of the frame.
        let (a, c) = (face_lo, face_hi);
        if side < 2 {
            lay.quad(Vec3::new(a.x, a.y, a.z), Vec3::new(a.x, a.y, c.z), Vec3::new(a.x, c.y, c.z), Vec3::new(a.x, c.y, a.z), art);
        } else {
            lay.quad(Vec3::new(a.x, a.y, a.z), Vec3::new(c.x, a.y, a.z), Vec3::new(c.x, c.y, a.z), Vec3::new(a.x, c.y, a.z), art);
        }
        return;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tiny_layout_has_rooms_doors_lights_and_furniture() {
        let spec = SceneSpec::preset("tiny").unwrap();
        let lay = build(&spec).unwrap();
        assert_eq!(lay.rooms.len(), 2);
        assert_eq!(lay.doors.len(), 1);
        assert_eq!(lay.lights.len(), 2);
        assert!(lay.tris.len() > 100, "{} triangles", lay.tris.len());
        assert!(lay.materials.iter().any(|m| m.ks > 0.0), "needs a glossy surface");
        let d = &lay.doors[0];
        assert!((d.center.x - 4.45).abs() < 1e-4, "door in the wall gap: {:?}", d.center);
        // Deterministic.
        let again = build(&spec).unwrap();
        assert_eq!(again.tris.len(), lay.tris.len());
        assert_eq!(again.tris[77].v, lay.tris[77].v);
    }

    #[test]
    fn rooms_that_do_not_touch_cannot_have_a_door() {
        let text =
            "name='x'\n[[rooms]]\nname='a'\nmin=[0,0]\nsize=[3,3]\n[[rooms]]\nname='b'\nmin=[5,0]\nsize=[3,3]\n[[doors]]\na='a'\nb='b'\n";
        let spec = SceneSpec::parse(text, "t").unwrap();
        let e = build(&spec).unwrap_err().to_string();
        assert!(e.contains("do not face each other"), "{e}");
    }
}
