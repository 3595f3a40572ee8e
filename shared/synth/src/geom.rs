//! Small vector maths and analytic ray-primitive intersection (ray intervals, so that parts can
//! be combined by constructive solid geometry: a bowl is a sphere minus a sphere, clipped).

pub type V3 = [f64; 3];
/// Row-major 3x3 matrix.
pub type M3 = [[f64; 3]; 3];

pub fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
pub fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
pub fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
pub fn scale(a: V3, s: f64) -> V3 {
    [a[0] * s, a[1] * s, a[2] * s]
}
pub fn cross(a: V3, b: V3) -> V3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
pub fn norm(a: V3) -> f64 {
    dot(a, a).sqrt()
}
pub fn normalize(a: V3) -> V3 {
    scale(a, 1.0 / norm(a))
}
pub fn mv(m: &M3, v: V3) -> V3 {
    [dot(m[0], v), dot(m[1], v), dot(m[2], v)]
}
pub fn transpose(m: &M3) -> M3 {
    [
        [m[0][0], m[1][0], m[2][0]],
        [m[0][1], m[1][1], m[2][1]],
        [m[0][2], m[1][2], m[2][2]],
    ]
}
pub fn mm(a: &M3, b: &M3) -> M3 {
    let bt = transpose(b);
    [
        [dot(a[0], bt[0]), dot(a[0], bt[1]), dot(a[0], bt[2])],
        [dot(a[1], bt[0]), dot(a[1], bt[1]), dot(a[1], bt[2])],
        [dot(a[2], bt[0]), dot(a[2], bt[1]), dot(a[2], bt[2])],
    ]
}
/// Rotation about +z by `a` radians (maps local to parent coordinates).
pub fn rot_z(a: f64) -> M3 {
    let (s, c) = a.sin_cos();
    [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
}

/// A ray interval `[t0, t1]` inside a solid (t0 <= t1).
pub type Iv = (f64, f64);

fn quadratic(a: f64, b: f64, c: f64) -> Option<Iv> {
    // a t^2 + 2 b t + c = 0
    let disc = b * b - a * c;
    if disc < 0.0 || a <= 0.0 {
        return None;
    }
    let s = disc.sqrt();
    Some(((-b - s) / a, (-b + s) / a))
}

fn slab(o: f64, d: f64, lo: f64, hi: f64) -> Option<Iv> {
    if d.abs() < 1e-12 {
        return (o >= lo && o <= hi).then_some((f64::NEG_INFINITY, f64::INFINITY));
    }
    // one division instead of two: the table and every box test three slabs per pixel
    let inv = 1.0 / d;
    let a = (lo - o) * inv;
    let b = (hi - o) * inv;
    Some(if a < b { (a, b) } else { (b, a) })
}

fn meet(a: Iv, b: Iv) -> Option<Iv> {
    let t0 = a.0.max(b.0);
    let t1 = a.1.min(b.1);
    (t0 <= t1).then_some((t0, t1))
}

/// An analytic convex primitive in its part's local frame (z up, metres).
#[derive(Debug, Clone, Copy)]
pub enum Shape {
    /// Axis-aligned ellipsoid with centre `c` and radii `r`.
    Ellipsoid { c: V3, r: V3 },
    /// Capped cylinder around the vertical axis through `c`, from `c.z` to `c.z + h`.
    Cylinder { c: V3, r: f64, h: f64 },
    /// Box with centre `c`, half extents `h`, turned about z by the angle whose cosine and
    /// sine are `cs` (precomputed: the table is tested at every pixel). Build with [`Shape::cuboid`].
    Box { c: V3, h: V3, cs: (f64, f64) },
    /// Capsule: all points within `r` of the segment `a`-`b`.
    Capsule { a: V3, b: V3, r: f64 },
}

impl Shape {
    /// A box turned by `yaw` radians about z.
    pub fn cuboid(c: V3, h: V3, yaw: f64) -> Shape {
        Shape::Box {
            c,
            h,
            cs: (yaw.cos(), yaw.sin()),
        }
    }

    /// The ray interval inside the shape, for the ray `o + t d`.
    pub fn interval(&self, o: V3, d: V3) -> Option<Iv> {
        match *self {
            Shape::Ellipsoid { c, r } => {
                let oc = sub(o, c);
                let os = [oc[0] / r[0], oc[1] / r[1], oc[2] / r[2]];
                let ds = [d[0] / r[0], d[1] / r[1], d[2] / r[2]];
                quadratic(dot(ds, ds), dot(os, ds), dot(os, os) - 1.0)
            }
            Shape::Cylinder { c, r, h } => {
                let ox = o[0] - c[0];
                let oy = o[1] - c[1];
                let a = d[0] * d[0] + d[1] * d[1];
                let cc = ox * ox + oy * oy - r * r;
                let radial = if a < 1e-18 {
                    (cc <= 0.0).then_some((f64::NEG_INFINITY, f64::INFINITY))?
                } else {
                    quadratic(a, ox * d[0] + oy * d[1], cc)?
                };
                meet(radial, slab(o[2], d[2], c[2], c[2] + h)?)
            }
            Shape::Box { c, h, cs } => {
                // rotate into the box frame by -yaw
                let (co, s) = (cs.0, -cs.1);
                let oc = sub(o, c);
                let ol = [co * oc[0] - s * oc[1], s * oc[0] + co * oc[1], oc[2]];
                let dl = [co * d[0] - s * d[1], s * d[0] + co * d[1], d[2]];
                let x = slab(ol[0], dl[0], -h[0], h[0])?;
                let y = slab(ol[1], dl[1], -h[1], h[1])?;
                let z = slab(ol[2], dl[2], -h[2], h[2])?;
                meet(meet(x, y)?, z)
            }
            Shape::Capsule { a, b, r } => {
                // Convex, so the union of body and end spheres is one interval: their hull.
                let mut best: Option<Iv> = None;
                let mut take = |iv: Option<Iv>| {
                    if let Some(iv) = iv {
                        best = Some(match best {
                            None => iv,
                            Some(bb) => (bb.0.min(iv.0), bb.1.max(iv.1)),
                        });
                    }
                };
                let rr = [r, r, r];
                take(Shape::Ellipsoid { c: a, r: rr }.interval(o, d));
                take(Shape::Ellipsoid { c: b, r: rr }.interval(o, d));
                let w = sub(b, a);
                let len = norm(w);
                if len > 1e-12 {
                    let e = scale(w, 1.0 / len);
                    let oa = sub(o, a);
                    let od = dot(oa, e);
                    let dd = dot(d, e);
                    let op = sub(oa, scale(e, od));
                    let dp = sub(d, scale(e, dd));
                    let body = quadratic(dot(dp, dp), dot(op, dp), dot(op, op) - r * r)
                        .and_then(|iv| meet(iv, slab(od, dd, 0.0, len)?));
                    take(body);
                }
                best
            }
        }
    }

    /// Axis-aligned bounds `(min, max)` in the part frame.
    pub fn bounds(&self) -> (V3, V3) {
        match *self {
            Shape::Ellipsoid { c, r } => (sub(c, r), add(c, r)),
            Shape::Cylinder { c, r, h } => {
                ([c[0] - r, c[1] - r, c[2]], [c[0] + r, c[1] + r, c[2] + h])
            }
            Shape::Box { c, h, cs } => {
                let (co, s) = cs;
                let ex = (co * h[0]).abs() + (s * h[1]).abs();
                let ey = (s * h[0]).abs() + (co * h[1]).abs();
                (
                    [c[0] - ex, c[1] - ey, c[2] - h[2]],
                    [c[0] + ex, c[1] + ey, c[2] + h[2]],
                )
            }
            Shape::Capsule { a, b, r } => {
                let mut lo = [0.0; 3];
                let mut hi = [0.0; 3];
                for k in 0..3 {
                    lo[k] = a[k].min(b[k]) - r;
                    hi[k] = a[k].max(b[k]) + r;
                }
                (lo, hi)
            }
        }
    }
}

/// One part of a solid: a shape, optionally minus a cavity, optionally clipped to a z range.
#[derive(Debug, Clone, Copy)]
pub struct Part {
    pub shape: Shape,
    pub minus: Option<Shape>,
    pub zclip: Option<(f64, f64)>,
}

impl Part {
    pub fn new(shape: Shape) -> Part {
        Part {
            shape,
            minus: None,
            zclip: None,
        }
    }
    pub fn minus(mut self, s: Shape) -> Part {
        self.minus = Some(s);
        self
    }
    pub fn zclip(mut self, lo: f64, hi: f64) -> Part {
        self.zclip = Some((lo, hi));
        self
    }

    /// Nearest entry `t > near` of the ray into the part.
    pub fn hit(&self, o: V3, d: V3, near: f64) -> Option<f64> {
        let mut iv = self.shape.interval(o, d)?;
        if let Some((lo, hi)) = self.zclip {
            iv = meet(iv, slab(o[2], d[2], lo, hi)?)?;
        }
        let first = |iv: Iv| (iv.1 > near).then_some(iv.0.max(near));
        match self.minus.and_then(|m| m.interval(o, d)) {
            Some(cav) if cav.0 < iv.1 && cav.1 > iv.0 => {
                // The cavity splits the interval into the part before it and the part after it.
                if iv.0 < cav.0 && cav.0 > near {
                    return Some(iv.0.max(near));
                }
                if cav.1 < iv.1 {
                    return first((cav.1, iv.1));
                }
                None
            }
            _ => first(iv),
        }
    }

    pub fn bounds(&self) -> (V3, V3) {
        let (mut lo, mut hi) = self.shape.bounds();
        if let Some((a, b)) = self.zclip {
            lo[2] = lo[2].max(a);
            hi[2] = hi[2].min(b);
        }
        (lo, hi)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sphere_and_box_hits() {
        let s = Part::new(Shape::Ellipsoid {
            c: [0.0, 0.0, 5.0],
            r: [1.0; 3],
        });
        assert!((s.hit([0.0; 3], [0.0, 0.0, 1.0], 1e-9).unwrap() - 4.0).abs() < 1e-12);
        let b = Part::new(Shape::cuboid([0.0, 0.0, 5.0], [1.0; 3], 0.3));
        assert!((b.hit([0.0; 3], [0.0, 0.0, 1.0], 1e-9).unwrap() - 4.0).abs() < 1e-12);
        // hollow: looking down into a cylinder cup hits the inner floor
        let cup = Part::new(Shape::Cylinder {
            c: [0.0; 3],
            r: 1.0,
            h: 2.0,
        })
        .minus(Shape::Cylinder {
            c: [0.0, 0.0, 0.5],
            r: 0.8,
            h: 2.0,
        });
        let t = cup.hit([0.0, 0.0, 10.0], [0.0, 0.0, -1.0], 1e-9).unwrap();
        assert!((t - 9.5).abs() < 1e-12);
        let t = cup.hit([0.9, 0.0, 10.0], [0.0, 0.0, -1.0], 1e-9).unwrap();
        assert!((t - 8.0).abs() < 1e-12);
        let cap = Part::new(Shape::Capsule {
            a: [-1.0, 0.0, 5.0],
            b: [1.0, 0.0, 5.0],
            r: 0.5,
        });
        assert!((cap.hit([0.0; 3], [0.0, 0.0, 1.0], 1e-9).unwrap() - 4.5).abs() < 1e-12);
    }
}
