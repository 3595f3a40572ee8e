//! The ten object models, built from analytic parts in the object frame: origin at the centre
//! of the object's footprint on the table, z up along the table normal, x along the object's
//! length. See the size table in the crate docs.

use crate::geom::{Part, Shape, V3};

/// Nominal size `[x, y, z]` in metres and per-dimension relative variation of each class, in
/// [`crate::CLASSES`] order. Sizes follow the Washington RGB-D Object categories.
pub const NOMINAL: [([f64; 3], f64); 10] = [
    ([0.080, 0.080, 0.075], 0.08), // apple: slightly flattened ellipsoid
    ([0.180, 0.040, 0.040], 0.08), // banana: arc of three capsules (chord x, thickness)
    ([0.175, 0.175, 0.065], 0.20), // bowl: spherical shell cap, open top, 14-21 cm
    ([0.190, 0.190, 0.095], 0.05), // cap: half-ellipsoid crown (x, y dia, height) + visor
    ([0.190, 0.070, 0.270], 0.05), // cereal_box: upright box
    ([0.080, 0.080, 0.095], 0.05), // coffee_mug: hollow cylinder (dia, height) + handle
    ([0.180, 0.040, 0.008], 0.06), // comb: thin flat box
    ([0.075, 0.075, 0.110], 0.05), // food_can: cylinder (dia, height)
    ([0.200, 0.080, 0.010], 0.06), // scissors: two blades + two ring handles
    ([0.066, 0.066, 0.122], 0.03), // soda_can: necked cylinder (dia, height)
];

/// Range of `cos(theta_max)` per class, in [`crate::CLASSES`] order: the Kinect v1 loses an
/// object's pixels seen at an incidence angle beyond `theta_max` (the projected dots smear
/// along the surface and no longer match); each object draws its own value from the range.
/// Matte surfaces: 72-80 degrees. Aluminium (soda cans) reflects the pattern away at
/// smaller angles: 62-72 degrees. Measured on the real turntable crops (30 degrees
/// elevation) by the width of valid depth in the middle third of each crop's rows against the
/// can's diameter: 0.92 for soda_can_1 and soda_can_2 (4 crops), about 0.89 without the
/// pixel of sensor bleed on each side. A cylinder seen at elevation `e` keeps `sin(phi)` of
/// its width where `cos(phi) = cos(theta_max) / cos(e)`, so 0.89 at 30 degrees is 67
/// degrees; the range gives 0.86 on the synthetic crops (renderer version 5). Through the
/// segment stage, desk_1's real cans (about 25 degrees elevation) are 5.7 cm wide between
/// the 5th and 95th percentile of their points, about 0.96 of their diameter.
///
/// Until renderer version 4 the range was 50-65 degrees, from the depth span of a crop's
/// row (`r (1 - cos theta_max)` for a cylinder of radius `r` seen from the side: soda_can_2
/// spans 15 mm of its 33 mm radius). That measure ignored the elevation and is likely
/// shortened by the sensor averaging depth across its matching window (version 5's cans
/// span 24 mm where the real ones span 17), and it made the cans far too narrow: 0.74 of their width at 30 degrees and, seen from 60
/// degrees, no side at all, only a lid. Models trained on them called real desk_1 cans
/// `food_can` (21 of 256 found cans over synthetic seeds 1-8 without scene data; 6 with
/// 62-72 degrees). The coffee mugs span 26-31 mm of 40 mm (about 74 degrees, matte).
pub const GRAZING_COS: [[f64; 2]; 10] = [
    MATTE,
    MATTE,
    MATTE,
    MATTE,
    MATTE,
    MATTE,
    MATTE,
    MATTE,
    MATTE,
    // soda_can: cos 72 deg, cos 62 deg
    [0.309_016_994_374_947_4, 0.469_471_562_785_890_8],
];

/// cos 80 deg, cos 72 deg.
const MATTE: [f64; 2] = [0.173_648_177_666_930_35, 0.309_016_994_374_947_4];

/// Parts of class `class` with per-dimension scale `s` applied to the nominal size.
pub fn build(class: usize, s: [f64; 3]) -> Vec<Part> {
    let (n, _) = NOMINAL[class.min(9)];
    let [x, y, z] = [n[0] * s[0], n[1] * s[1], n[2] * s[2]];
    match class {
        0 => vec![Part::new(Shape::Ellipsoid {
            c: [0.0, 0.0, z / 2.0],
            r: [x / 2.0, y / 2.0, z / 2.0],
        })],
        1 => {
            // Three capsules along a circular arc of sagitta 0.17 * chord, lying on the table.
            let r = y / 2.0;
            let chord = x - 2.0 * r;
            let sag = 0.17 * x;
            let pts: Vec<V3> = (0..4)
                .map(|i| {
                    let u = -1.0 + 2.0 * i as f64 / 3.0;
                    [u * chord / 2.0, sag * (1.0 - u * u) - sag / 2.0, r]
                })
                .collect();
            (0..3)
                .map(|i| {
                    Part::new(Shape::Capsule {
                        a: pts[i],
                        b: pts[i + 1],
                        r,
                    })
                })
                .collect()
        }
        2 => {
            // Sphere through the rim circle (radius x/2 at height z) and the base, cut flat
            // 3 mm above its bottom so it stands; the cavity is the same sphere 6 mm smaller.
            let rim = x / 2.0;
            let foot = 0.003;
            let h = z + foot;
            let rad = (rim * rim + h * h) / (2.0 * h);
            let c = [0.0, 0.0, rad - foot];
            let wall = 0.006;
            vec![
                Part::new(Shape::Ellipsoid { c, r: [rad; 3] })
                    .minus(Shape::Ellipsoid {
                        c,
                        r: [rad - wall; 3],
                    })
                    .zclip(0.0, z),
            ]
        }
        3 => {
            // The visor of a cap lying crown up is not flat on the table: it arches across its
            // width and rises towards the crown (desk_1's caps hold theirs about 4 cm above
            // the table). The earlier flat 8 mm brim sank into the table's band and left a bare
            // dome, much like a bowl turned over; real caps were called `bowl`.
            let r = [x / 2.0, y / 2.0, z];
            let brim = 0.07 * s[0];
            let c = [x / 2.0 - 0.01, 0.0, 0.0];
            let rv = [brim + 0.01, y * 0.42, 0.3 * z];
            vec![
                Part::new(Shape::Ellipsoid { c: [0.0; 3], r }).zclip(0.0, z),
                Part::new(Shape::Ellipsoid { c, r: rv }).zclip(0.0, rv[2]),
            ]
        }
        4 | 6 => vec![Part::new(Shape::cuboid(
            [0.0, 0.0, z / 2.0],
            [x / 2.0, y / 2.0, z / 2.0],
            0.0,
        ))],
        5 => {
            let r = x / 2.0;
            let wall = 0.004;
            let hr = 0.006; // handle tube radius
            let hx = r + 0.025;
            let (zb, zt) = (z * 0.25, z * 0.8);
            let cap = |a: V3, b: V3| Part::new(Shape::Capsule { a, b, r: hr });
            vec![
                Part::new(Shape::Cylinder {
                    c: [0.0; 3],
                    r,
                    h: z,
                })
                .minus(Shape::Cylinder {
                    c: [0.0, 0.0, 0.008],
                    r: r - wall,
                    h: z,
                }),
                cap([r - 0.004, 0.0, zt], [hx, 0.0, zt]),
                cap([hx, 0.0, zt], [hx, 0.0, zb]),
                cap([hx, 0.0, zb], [r - 0.004, 0.0, zb]),
            ]
        }
        7 => vec![Part::new(Shape::Cylinder {
            c: [0.0; 3],
            r: x / 2.0,
            h: z,
        })],
        9 => {
            // A drink can is necked: its top 14 mm (of 122) narrow to a lid of about 82 % of
            // the body's diameter, here in two steps. Plain cylinders made soda cans and food
            // cans differ only by 10 % in size, and real soda cans went to `food_can`.
            let r = x / 2.0;
            let step = 0.007 * z / 0.122;
            let body = z - 2.0 * step;
            vec![
                Part::new(Shape::Cylinder {
                    c: [0.0; 3],
                    r,
                    h: body,
                }),
                Part::new(Shape::Cylinder {
                    c: [0.0, 0.0, body],
                    r: 0.91 * r,
                    h: step,
                }),
                Part::new(Shape::Cylinder {
                    c: [0.0, 0.0, body + step],
                    r: 0.82 * r,
                    h: step,
                }),
            ]
        }
        _ => {
            // Scissors: blades from the pivot to the tip, ring handles behind the pivot.
            let t = z;
            let blade_len = 0.6 * x;
            let pivot = x / 2.0 - blade_len;
            let ring = y / 4.0;
            let mut parts = Vec::new();
            for side in [-1.0, 1.0] {
                let ang = side * 0.06;
                parts.push(Part::new(Shape::cuboid(
                    [
                        pivot + blade_len / 2.0,
                        side * 0.002,
                        t * 0.25 + 0.25 * t * (side + 1.0),
                    ],
                    [blade_len / 2.0, 0.008, t * 0.25],
                    ang,
                )));
                let hc = [-x / 2.0 + ring, side * (y / 2.0 - ring), 0.0];
                parts.push(
                    Part::new(Shape::Cylinder {
                        c: hc,
                        r: ring,
                        h: t,
                    })
                    .minus(Shape::Cylinder {
                        c: [hc[0], hc[1], -1.0],
                        r: ring * 0.62,
                        h: 2.0,
                    }),
                );
                parts.push(Part::new(Shape::cuboid(
                    [
                        (hc[0] + ring + pivot) / 2.0,
                        side * (y / 2.0 - ring) / 2.0,
                        t / 2.0,
                    ],
                    [(pivot - hc[0] - ring) / 2.0 + 0.004, 0.004, t / 2.0],
                    -side * ((y / 2.0 - ring) / (pivot - hc[0])).atan(),
                )));
            }
            parts
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Height of the surface a vertical ray from above meets at `(x, y)`, 0 for the table.
    fn top(parts: &[Part], x: f64, y: f64) -> f64 {
        let o = [x, y, 1.0];
        parts
            .iter()
            .filter_map(|p| p.hit(o, [0.0, 0.0, -1.0], 1e-9))
            .map(|t| 1.0 - t)
            .fold(0.0, f64::max)
    }

    #[test]
    fn soda_can_is_necked_and_food_can_is_not() {
        let s = build(9, [1.0; 3]);
        let r = 0.033;
        assert!((top(&s, 0.5 * r, 0.0) - 0.122).abs() < 1e-9);
        // On the shoulder's upper step, then its lower step, then the body's top edge.
        assert!((top(&s, 0.88 * r, 0.0) - 0.115).abs() < 1e-9);
        assert!((top(&s, 0.95 * r, 0.0) - 0.108).abs() < 1e-9);
        let f = build(7, [1.0; 3]);
        assert!((top(&f, 0.95 * 0.0375, 0.0) - 0.110).abs() < 1e-9);
    }

    #[test]
    fn cap_visor_arches_above_the_table() {
        let c = build(3, [1.0; 3]);
        // Just in front of the crown (radius 0.095 along x) the visor stands 2.0-2.85 cm
        // high, half-way along it lower, and it arches across: lower off its middle.
        let near = top(&c, 0.10, 0.0);
        let mid = top(&c, 0.12, 0.0);
        let side = top(&c, 0.12, 0.05);
        assert!((0.020..=0.0285).contains(&near), "{near}");
        assert!(mid > 0.008 && mid < near, "{mid} {near}");
        assert!(side > 0.0 && side < mid, "{side} {mid}");
        // Beyond its tip: the table.
        assert_eq!(top(&c, 0.17, 0.0), 0.0);
    }
}
