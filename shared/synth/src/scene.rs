//! Scene sampling (table, floor, walls, camera, objects) and ray casting.

use crate::geom::*;
use crate::objects;
use crate::{PlaneKind, SceneConfig};
use rand::RngCore;
use rand_chacha::ChaCha8Rng;

/// Elevations of the random views (video 5), degrees above the table. Down to 8 because a
/// robot's camera (0.5-1.2 m up) or a person's at the far end of a long table sees objects
/// from nearly the side: trained on 20-75 only, bowls seen from 8-15 degrees were named
/// right 2 times in 40 and mugs 22 in 47 (renderer version 6 raised these; see
/// `docs/measurements.md`).
const RANDOM_ELEVATION_DEG: (f64, f64) = (8.0, 75.0);

/// Least share of an edge-cut object's projected box left in the image. Less than this and
/// what is left (a rim, a box's corner) no longer shows its class.
const EDGE_CUT_MIN_SHARE: f64 = 0.4;

pub fn uni(rng: &mut ChaCha8Rng, a: f64, b: f64) -> f64 {
    // 53 random bits: platform independent, unlike some library range samplers.
    let u = (rng.next_u64() >> 11) as f64 * (1.0 / 9_007_199_254_740_992.0);
    a + (b - a) * u
}

pub fn pick(rng: &mut ChaCha8Rng, n: usize) -> usize {
    ((rng.next_u64() >> 11) as f64 * (1.0 / 9_007_199_254_740_992.0) * n as f64) as usize % n.max(1)
}

/// A rigid solid: parts in its local frame, plus the camera ray in that frame.
pub struct Solid {
    pub parts: Vec<Part>,
    /// Camera-frame direction to local direction.
    pub rot: M3,
    /// Camera origin in local coordinates.
    pub origin: V3,
    pub lo: V3,
    pub hi: V3,
}

impl Solid {
    fn new(parts: Vec<Part>, rot: M3, origin: V3) -> Solid {
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in &parts {
            let (a, b) = p.bounds();
            for k in 0..3 {
                lo[k] = lo[k].min(a[k]);
                hi[k] = hi[k].max(b[k]);
            }
        }
        Solid {
            parts,
            rot,
            origin,
            lo,
            hi,
        }
    }

    /// Local point to camera frame.
    pub fn to_camera(&self, p: V3) -> V3 {
        // rot is orthonormal: camera = rot^T (local - origin)
        mv(&transpose(&self.rot), sub(p, self.origin))
    }

    fn corners(&self) -> [V3; 8] {
        let mut c = [[0.0; 3]; 8];
        for (i, cc) in c.iter_mut().enumerate() {
            for k in 0..3 {
                cc[k] = if i >> k & 1 == 0 {
                    self.lo[k]
                } else {
                    self.hi[k]
                };
            }
            *cc = self.to_camera(*cc);
        }
        c
    }

    /// Nearest hit `(t, part)` of the camera ray with direction `r` (z = 1, so t is depth).
    fn hit(&self, r: V3) -> Option<(f64, usize)> {
        let d = mv(&self.rot, r);
        let mut best: Option<(f64, usize)> = None;
        for (i, p) in self.parts.iter().enumerate() {
            if let Some(t) = p.hit(self.origin, d, 1e-6)
                && best.is_none_or(|b| t < b.0)
            {
                best = Some((t, i));
            }
        }
        best
    }
}

pub struct Cam {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub w: usize,
    pub h: usize,
}

impl Cam {
    /// Ray slopes per column and row: pixel `(u, v)` looks along `(au[u], bv[v], 1)`.
    pub fn ray_tables(&self) -> (Vec<f64>, Vec<f64>) {
        let au = (0..self.w)
            .map(|u| (u as f64 - self.cx) / self.fx)
            .collect();
        let bv = (0..self.h)
            .map(|v| (v as f64 - self.cy) / self.fy)
            .collect();
        (au, bv)
    }

    /// Pixel box `[u0, u1) x [v0, v1)` covering the solid's bounds, the whole image if it
    /// reaches behind the camera.
    fn screen_box(&self, s: &Solid) -> (usize, usize, usize, usize) {
        let mut u0 = f64::INFINITY;
        let mut u1 = f64::NEG_INFINITY;
        let mut v0 = f64::INFINITY;
        let mut v1 = f64::NEG_INFINITY;
        for p in s.corners() {
            if p[2] < 0.02 {
                return (0, self.w, 0, self.h);
            }
            let u = self.fx * p[0] / p[2] + self.cx;
            let v = self.fy * p[1] / p[2] + self.cy;
            u0 = u0.min(u);
            u1 = u1.max(u);
            v0 = v0.min(v);
            v1 = v1.max(v);
        }
        let cl = |x: f64, n: usize| x.clamp(0.0, n as f64) as usize;
        (
            cl(u0.floor() - 1.0, self.w),
            cl(u1.ceil() + 2.0, self.w),
            cl(v0.floor() - 1.0, self.h),
            cl(v1.ceil() + 2.0, self.h),
        )
    }

    /// The share of the solid's projected bounding box that lies in the image, if all of it
    /// is at least `min_z` in front of the camera.
    fn box_share_in_view(&self, s: &Solid, min_z: f64) -> Option<f64> {
        let (mut u0, mut u1, mut v0, mut v1) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        for p in s.corners() {
            if p[2] < min_z {
                return None;
            }
            let u = self.fx * p[0] / p[2] + self.cx;
            let v = self.fy * p[1] / p[2] + self.cy;
            (u0, u1, v0, v1) = (u0.min(u), u1.max(u), v0.min(v), v1.max(v));
        }
        let area = (u1 - u0) * (v1 - v0);
        let cu = (u1.min(self.w as f64) - u0.max(0.0)).max(0.0);
        let cv = (v1.min(self.h as f64) - v0.max(0.0)).max(0.0);
        (area > 0.0).then(|| cu * cv / area)
    }

    fn inside(&self, s: &Solid, min_z: f64) -> bool {
        s.corners().iter().all(|p| {
            let u = self.fx * p[0] / p[2] + self.cx;
            let v = self.fy * p[1] / p[2] + self.cy;
            p[2] >= min_z
                && u >= 2.0
                && v >= 2.0
                && u <= self.w as f64 - 3.0
                && v <= self.h as f64 - 3.0
        })
    }
}

pub struct PlacedObject {
    pub class: usize,
    pub yaw: f64,
    pub solid: Solid,
    /// Object (box-centred) to camera rotation.
    pub rotation: M3,
    pub center: V3,
}

pub struct Scene {
    /// Infinite planes in the camera frame, `n . p + d = 0`, d > 0.
    pub planes: Vec<(PlaneKind, V3, f64)>,
    /// Table top first, then the legs.
    pub table: Vec<Solid>,
    pub table_plane: (V3, f64),
    pub objects: Vec<PlacedObject>,
    pub elevation: f64,
    pub azimuth: f64,
    pub distance: f64,
    pub roll: f64,
    pub video: u8,
}

fn plane_to_camera(r: &M3, c: V3, n: V3, d: f64) -> (V3, f64) {
    // p_t = R^T p_c + C: n.(R^T p_c) + n.C + d = 0
    let nc = mv(r, n);
    let dc = d + dot(n, c);
    if dc < 0.0 {
        (scale(nc, -1.0), -dc)
    } else {
        (nc, dc)
    }
}

/// Samples a scene; objects that could not be placed in 80 tries are left out.
pub fn sample(rng: &mut ChaCha8Rng, cfg: &SceneConfig, classes: &[usize], cam: &Cam) -> Scene {
    let deg = std::f64::consts::PI / 180.0;
    // Table in its own frame: top at z = 0, centre at the origin, x along its length.
    let len = uni(rng, 0.9, 1.6);
    let wid = uni(rng, 0.7, 1.1);
    let height = uni(rng, 0.6, 0.9);
    let tilt = uni(rng, 0.0, 3.0) * deg;
    let tilt_dir = uni(rng, 0.0, 360.0) * deg;
    let n_floor = [
        tilt.sin() * tilt_dir.cos(),
        tilt.sin() * tilt_dir.sin(),
        tilt.cos(),
    ];
    // Viewpoint: Washington-like elevations (video 1, 2, 4 = 30, 45, 60 degrees) or random.
    // Drawn even with a fixed elevation range, so the frame's later draws (distance,
    // azimuth, objects) come from the same place in the stream either way.
    let mixed = uni(rng, 0.0, 1.0);
    let (elev, video) = if let Some((a, b)) = cfg.elevation_deg {
        (uni(rng, a, b), 5u8)
    } else if mixed < cfg.random_view_fraction {
        (
            uni(rng, RANDOM_ELEVATION_DEG.0, RANDOM_ELEVATION_DEG.1),
            5u8,
        )
    } else {
        let k = pick(rng, 3);
        ([30.0, 45.0, 60.0][k] + uni(rng, -3.0, 3.0), [1u8, 2, 4][k])
    };
    let dist = uni(rng, cfg.distance_m.0, cfg.distance_m.1);
    let az = uni(rng, 0.0, 360.0);
    let roll = uni(rng, -2.0, 2.0);
    let region = (0.25 * dist).clamp(0.18, wid.min(len) / 2.0 - 0.05);
    let cxt = uni(rng, -len / 2.0 + region + 0.03, len / 2.0 - region - 0.03);
    let cyt = uni(rng, -wid / 2.0 + region + 0.03, wid / 2.0 - region - 0.03);
    let target = [cxt, cyt, 0.04];
    let h = [(az * deg).cos(), (az * deg).sin(), 0.0];
    let (se, ce) = (elev * deg).sin_cos();
    let cpos = add(sub(target, scale(h, dist * ce)), [0.0, 0.0, dist * se]);
    let f = normalize(sub(target, cpos));
    let right0 = normalize(cross(f, [0.0, 0.0, 1.0]));
    let down0 = cross(f, right0);
    let (sr, cr) = (roll * deg).sin_cos();
    let right = add(scale(right0, cr), scale(down0, sr));
    let down = sub(scale(down0, cr), scale(right0, sr));
    let rc: M3 = [right, down, f];
    let rct = transpose(&rc);

    // Planes: floor, walls behind the table (vertical to the floor), table top.
    let mut planes = Vec::new();
    let (nf, df) = plane_to_camera(&rc, cpos, n_floor, height);
    planes.push((PlaneKind::Floor, nf, df));
    let corners = [
        [-len / 2.0, -wid / 2.0, 0.0],
        [len / 2.0, -wid / 2.0, 0.0],
        [-len / 2.0, wid / 2.0, 0.0],
        [len / 2.0, wid / 2.0, 0.0],
    ];
    let mut walls = vec![h];
    if uni(rng, 0.0, 1.0) < 0.5 {
        let side = if uni(rng, 0.0, 1.0) < 0.5 { 1.0 } else { -1.0 };
        walls.push([-h[1] * side, h[0] * side, 0.0]);
    }
    for (i, w) in walls.iter().enumerate() {
        let wf = normalize(sub(*w, scale(n_floor, dot(*w, n_floor))));
        let far = corners
            .iter()
            .map(|c| dot(sub(*c, target), wf))
            .fold(f64::NEG_INFINITY, f64::max);
        let gap = if i == 0 {
            uni(rng, 0.3, 1.5)
        } else {
            uni(rng, 0.3, 1.2)
        };
        let p0 = add(target, scale(wf, far + gap));
        let n = scale(wf, -1.0);
        let (nw, dw) = plane_to_camera(&rc, cpos, n, -dot(n, p0));
        planes.push((PlaneKind::Wall, nw, dw));
    }
    let table_plane = plane_to_camera(&rc, cpos, [0.0, 0.0, 1.0], 0.0);
    let thick = 0.03;
    let mut tparts = vec![Part::new(Shape::cuboid(
        [0.0, 0.0, -thick / 2.0],
        [len / 2.0, wid / 2.0, thick / 2.0],
        0.0,
    ))];
    for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
        let lh = (height + 0.05 - thick) / 2.0;
        tparts.push(Part::new(Shape::cuboid(
            [
                sx * (len / 2.0 - 0.06),
                sy * (wid / 2.0 - 0.06),
                -thick - lh,
            ],
            [0.025, 0.025, lh],
            0.0,
        )));
    }
    // Top and legs are separate solids so that each is tested only over its own screen box.
    let table: Vec<Solid> = tparts
        .into_iter()
        .map(|p| Solid::new(vec![p], rct, cpos))
        .collect();

    // Objects: rejection sampling of non-overlapping footprints inside the view; an
    // edge-cut object is drawn anywhere on the table and kept only where the image's edge
    // cuts it (falling back to the whole placement when no such place is found).
    let n_obj = cfg.min_objects + pick(rng, cfg.max_objects.saturating_sub(cfg.min_objects) + 1);
    let mut objects: Vec<PlacedObject> = Vec::new();
    let mut discs: Vec<(f64, f64, f64, f64)> = Vec::new();
    for _ in 0..n_obj {
        let class = classes[pick(rng, classes.len())];
        let var = objects::NOMINAL[class].1;
        let s = [
            1.0 + var * uni(rng, -1.0, 1.0),
            1.0 + var * uni(rng, -1.0, 1.0),
            1.0 + var * uni(rng, -1.0, 1.0),
        ];
        let parts = objects::build(class, s);
        // Drawn only when asked for, so that the default renders as before the option.
        let cut = cfg.edge_cut_fraction > 0.0 && uni(rng, 0.0, 1.0) < cfg.edge_cut_fraction;
        // An edge-cut object's 80 tries come first, then the 80 whole ones; a close
        // object's 80 tries beside another come first too.
        let close = cfg.close_gap_m.filter(|_| !objects.is_empty());
        let tries = if cut || close.is_some() { 160 } else { 80 };
        for t in 0..tries {
            let cut_try = cut && t < 80;
            let close_try = !cut && close.is_some() && t < 80;
            let yaw = uni(rng, 0.0, 2.0 * std::f64::consts::PI);
            let mut pos = if cut_try {
                [
                    uni(rng, -len / 2.0, len / 2.0),
                    uni(rng, -wid / 2.0, wid / 2.0),
                    0.0,
                ]
            } else {
                let rr = region * uni(rng, 0.0, 1.0).sqrt();
                let ang = uni(rng, 0.0, 2.0 * std::f64::consts::PI);
                [cxt + rr * ang.cos(), cyt + rr * ang.sin(), 0.0]
            };
            // Beside object j: its tight disc, this one's, the gap and up to 2 cm more.
            let beside = if close_try {
                let j = pick(rng, discs.len());
                let ang = uni(rng, 0.0, 2.0 * std::f64::consts::PI);
                let extra = uni(rng, 0.0, 0.02);
                Some((j, ang, extra))
            } else {
                None
            };
            let rz = rot_z(yaw);
            let rzt = transpose(&rz);
            // d_l = Rz^T R^T r ; o_l = Rz^T (C - pos)
            let mut solid = Solid::new(parts.clone(), mm(&rzt, &rct), mv(&rzt, sub(cpos, pos)));
            // footprint radius: farthest corner of the local box from the object's origin
            let mx = solid.lo[0].abs().max(solid.hi[0].abs());
            let my = solid.lo[1].abs().max(solid.hi[1].abs());
            let rad = (mx * mx + my * my).sqrt();
            let tight = mx.max(my);
            if let (Some((j, ang, extra)), Some(g)) = (beside, close) {
                let (x, y, _, tj) = discs[j];
                let d = tj + tight + g + extra;
                pos = [x + d * ang.cos(), y + d * ang.sin(), 0.0];
                // The local box does not depend on the position, only the origin moves.
                solid.origin = mv(&rzt, sub(cpos, pos));
            }
            let on_table = pos[0].abs() + rad < len / 2.0 && pos[1].abs() + rad < wid / 2.0;
            let free = discs.iter().all(|&(x, y, r, tr)| {
                let d = ((x - pos[0]).powi(2) + (y - pos[1]).powi(2)).sqrt();
                match close {
                    Some(g) => d > tr + tight + g - 1e-9,
                    None => d > r + rad + 0.01,
                }
            });
            let min_z = cfg.range_m.0 + 0.05;
            let in_view = if cut_try {
                !cam.inside(&solid, min_z)
                    && cam
                        .box_share_in_view(&solid, min_z)
                        .is_some_and(|f| f >= EDGE_CUT_MIN_SHARE)
            } else {
                cam.inside(&solid, min_z)
            };
            if !on_table || !free || !in_view {
                continue;
            }
            let mid = scale(add(solid.lo, solid.hi), 0.5);
            let center = solid.to_camera(mid);
            discs.push((pos[0], pos[1], rad, tight));
            objects.push(PlacedObject {
                class,
                yaw,
                rotation: mm(&rc, &rz),
                center,
                solid,
            });
            break;
        }
    }
    Scene {
        planes,
        table,
        table_plane,
        objects,
        elevation: elev,
        azimuth: az,
        distance: dist,
        roll,
        video,
    }
}

/// Ideal ray-cast depth (metres, 0 = nothing hit), instance (object index + 1) and plane
/// label (index into `scene.planes` + 1, the table top being the last plane).
pub fn raycast(scene: &Scene, cam: &Cam) -> (Vec<f64>, Vec<u16>, Vec<u8>) {
    let (w, h) = (cam.w, cam.h);
    let n = w * h;
    let mut z = vec![f64::INFINITY; n];
    let mut inst = vec![0u16; n];
    let mut lab = vec![0u8; n];
    let (au, bv) = cam.ray_tables();
    for v in 0..h {
        for u in 0..w {
            let i = v * w + u;
            for (k, (_, nn, d)) in scene.planes.iter().enumerate() {
                let den = nn[0] * au[u] + nn[1] * bv[v] + nn[2];
                if den < -1e-12 {
                    let t = d / -den;
                    if t < z[i] {
                        z[i] = t;
                        lab[i] = k as u8 + 1;
                    }
                }
            }
        }
    }
    let table_label = scene.planes.len() as u8 + 1;
    for (k, solid) in scene.table.iter().enumerate() {
        let (u0, u1, v0, v1) = cam.screen_box(solid);
        for v in v0..v1 {
            for u in u0..u1 {
                let i = v * w + u;
                let r = [au[u], bv[v], 1.0];
                if let Some((t, _)) = solid.hit(r)
                    && t < z[i]
                {
                    z[i] = t;
                    // Only the top face of the top slab is the table plane.
                    let p = add(solid.origin, scale(mv(&solid.rot, r), t));
                    lab[i] = if k == 0 && p[2] > -1e-6 {
                        table_label
                    } else {
                        0
                    };
                }
            }
        }
    }
    for (k, o) in scene.objects.iter().enumerate() {
        let (u0, u1, v0, v1) = cam.screen_box(&o.solid);
        for v in v0..v1 {
            for u in u0..u1 {
                let i = v * w + u;
                if let Some((t, _)) = o.solid.hit([au[u], bv[v], 1.0])
                    && t < z[i]
                {
                    z[i] = t;
                    inst[i] = k as u16 + 1;
                    lab[i] = 0;
                }
            }
        }
    }
    for x in z.iter_mut() {
        if !x.is_finite() {
            *x = 0.0;
        }
    }
    (z, inst, lab)
}
