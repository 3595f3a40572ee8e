//! Procedural indoor tabletop depth scenes with exact per-pixel ground truth.
//!
//! Each frame is an independent scene drawn from a ChaCha8 generator seeded by `(seed, index)`
//! through a fixed SplitMix64 mixing ([`frame_seed`]): a floor, a table (top 0.6-0.9 m above
//! the floor, 0.9-1.6 x 0.7-1.1 m, 3 cm thick, four legs, tilted up to 3 degrees against the
//! floor), one wall behind the table and in half the scenes a second, perpendicular wall, and
//! `min_objects..=max_objects` objects resting on the table at random positions and yaws with
//! non-overlapping footprints. Depth is ray cast against analytic primitives (planes, boxes,
//! ellipsoids, cylinders, capsules, with cavities and clipping for bowls, mugs and caps),
//! nearest hit per pixel, and written with the instance (and plane) that was hit.
//!
//! # Camera
//! Camera frame x right, y down, z forward, pinhole [`Intrinsics::WASHINGTON`] scaled to the
//! frame size. 75 % of the frames (by default) use the Washington RGB-D Object elevations,
//! 30, 45 or 60 degrees (+-3) above the table plane (videos 1, 2, 4 of the real dataset); the
//! rest a random elevation in 8-75 degrees (video 5). Distance 0.6-1.5 m to a point 4 cm above
//! the table at the centre of the object area, any azimuth, roll +-2 degrees. Every object's
//! bounding box projects fully inside the image and at least 0.55 m from the camera; objects
//! that end up with fewer than `min_visible_px` visible pixels (occluded) are removed.
//!
//! # Object sizes
//! Nominal `x` (length) x `y` (width) x `z` (height) in cm; every dimension of every instance
//! is scaled by `1 + v * U(-1, 1)`:
//!
//! | class | model | nominal cm | v |
//! |---|---|---|---|
//! | apple | ellipsoid | 8.0 x 8.0 x 7.5 | 8 % |
//! | banana | three capsules on an arc (sagitta 0.17 x length) | 18 x 4 x 4 | 8 % |
//! | bowl | spherical shell through rim and base, 6 mm wall, open top, flat foot | 17.5 dia x 6.5 | 20 % |
//! | cap | half-ellipsoid crown + visor 7 cm forward: a half-ellipsoid arched across, rising to 0.3 x the crown height at the crown | 19 dia x 9.5 (+ visor) | 5 % |
//! | cereal_box | upright box | 19 x 7 x 27 | 5 % |
//! | coffee_mug | hollow cylinder, 4 mm wall, + handle of three capsules | 8 dia x 9.5 | 5 % |
//! | comb | flat box | 18 x 4 x 0.8 | 6 % |
//! | food_can | cylinder | 7.5 dia x 11 | 5 % |
//! | scissors | two thin blades + two ring handles + arms | 20 x 8 x 1 | 6 % |
//! | soda_can | cylinder, necked over its top 14 mm in two steps to 82 % of its diameter | 6.6 dia x 12.2 | 3 % |
//!
//! Bowls vary most: the two real bowls of `washington-object` are 15 and 18 cm across (mask
//! width), and with the earlier 16 cm +-5 % a model trained on synthetic bowls called 99.7 %
//! of the real bowl_1 crops `cap` (91.9 % right with 16.5 cm +-12 % on 2026-12-15; 32.1 % on
//! 2026-12-17, see `docs/measurements.md`). Through the descriptor stage the real
//! crops still came out larger than every synthetic bowl: principal extents (5th-95th
//! percentile) of bowl_2's crops 6.68 and of bowl_1's 6.8-7.3 descriptor units against a
//! synthetic mean of 5.68 and 90th percentile of 6.21 with 16.5 cm +-12 %. Trained as the
//! scenes must-show trains but without bowl_1, a model then named 23.6 % of bowl_1's crops
//! (its 45- and 60-degree videos all `cereal_box` and `cap`); with 17.5 cm +-20 % (14-21 cm,
//! the range of real soup and cereal bowls) 100 % with codebook seeds 0, 7, 1 and 2 (2026-12-18).
//!
//! # Sensor model (Kinect v1), see [`NoiseParams`]
//! In order: grazing-incidence loss on objects (a pixel whose viewing ray meets the surface
//! at more than the object's `theta_max` is lost; `theta_max` drawn per object from
//! [`objects::GRAZING_COS`]: 72-80 degrees for matte classes, 62-72 for aluminium soda
//! cans), projector shadow (projector 7.5 cm to the right of the IR camera; a pixel is lost
//! when a nearer surface on its image row hides it from the projector, which is exact for a
//! pure x baseline because the projector's epipolar lines are the rows), edge dropouts (a pixel
//! beside a jump of more than 2 cm is lost with probability 0.1), random dropouts (0.05 %),
//! near-Gaussian disparity noise (sigma_d px; an Irwin-Hall sum of four uniforms, so no libm
//! function is involved; white by default, correlated across neighbours with
//! [`NoiseParams::correlated`]), quantisation of disparity `f b / z` (f = 580 px,
//! b = 7.5 cm) to 1/8 px, rounding to mm, and the valid range 0.5-4 m (outside: 0). The range
//! also applies with `noise: false`, which otherwise gives the exact ray-cast depth in mm.
//!
//! # Calibration against the real frames (test `calibration::real_vs_synthetic`)
//! Both sides are measured the same way, by total-least-squares planes fitted to 20 x 20 px
//! patches (two rounds of 3-sigma rejection), median over patches.
//!
//! | measure | real | synthetic (defaults) |
//! |---|---|---|
//! | plane residual, flat board behind the turntable (`washington-object-full` apple + bowl, 5 frames) | 1.39 mm at z = 1.065 m (1.22e-3 z^2) | 1.49 mm at z = 1.057 m (1.33e-3 z^2); correlated 1.39 mm at z = 1.057 m (1.24e-3 z^2) |
//! | lag-1 autocorrelation of that residual, along rows / columns | 0.72 / 0.61 | 0.01 / -0.01; correlated 0.69 / 0.61 |
//! | invalid fraction within 2 px of a 5-30 cm depth edge, median per frame | 0.118 (`washington-object-full`), 0.301 (Scenes `desk_1`, 49 frames) | 0.316 (20 scenes; 0.248 before the grazing loss) |
//!
//! The disparity sigma of 0.045 px (1.03e-3 z^2 before quantisation) was chosen for the first
//! row with the synthetic board turned 10 degrees about the vertical axis, where it gave
//! 1.41 mm. The test's board now slopes as the real one does (0.48 mm/px down the image,
//! 0.07 across), which crosses more quantisation steps per patch: 1.49 mm, 9 % above the
//! real figure (the test allows 30 %). The default white noise misses the second row: real Kinect
//! error is shared by neighbouring pixels (on the real turntable crops at 0.65-0.85 m, 65 %
//! of horizontal neighbours have equal depth, against 44-48 % synthetic with white noise and
//! 53-60 % with [`NoiseParams::correlated`], which matches both rows but is not the default;
//! its doc comment says why). Edge loss is dominated by the projector shadow, which follows
//! from the geometry (7.5 cm baseline); it depends on the scene's jumps and distances, so the
//! test only asks the synthetic value to lie in the span of the two real sets (widened 1.5x).
//! Random dropouts (0.05 %) match the 0.04-0.1 % of invalid pixels inside flat real patches.
//!
//! The grazing loss follows the turntable crops of `washington-object` (30 degrees
//! elevation): the width of valid depth in the middle third of a crop's rows is 0.92 of a
//! real soda can's diameter (4 crops; about 0.89 without the pixel of sensor bleed each
//! side) against 0.86 for synthetic ones (renderer version 5, 23 crops). The two depth
//! measures of a can disagree under this model: a real row spans 17 mm in depth, the
//! synthetic 24 mm (version 4's narrower cans matched the span, 17 mm, at 0.74 of the
//! width). The width is the one the descriptor's extents, area and curvatures see, and
//! models trained on version 4 called real cans `food_can` (see [`objects::GRAZING_COS`]);
//! the real span is likely shortened by the sensor averaging depth across its matching
//! window. Coffee mugs span 26-31 mm of 40 mm. Without any loss the synthetic cans spanned
//! their full radius in depth, and a model trained on them called real cans `banana` or
//! `food_can`.

// Pixel loops index several parallel buffers (depth, instance, labels, ray tables) by the
// same (u, v); iterator chains would hide that.
#![allow(clippy::needless_range_loop)]

mod dataset;
pub mod geom;
pub mod mat;
mod noise;
mod objects;
mod scene;

pub use dataset::{DatasetSummary, Layout, write_dataset};
pub use depthflow_contract::{Intrinsics, PixelBox};
pub use noise::{NoiseParams, apply_sensor};
pub use objects::NOMINAL;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use thiserror::Error;

/// Version of the rendered output: bumped whenever the same `(seed, index)` renders
/// differently (the pinned checksum in `tests/render.rs` changes with it), so caches of
/// things trained on synthetic scenes (the default model) are rebuilt. 2: grazing-incidence
/// loss, wider bowl sizes. 3: necked soda cans, arched cap visors. 4: bowls 17.5 cm +-20 %.
/// 5: soda cans lose their side beyond 62-72 degrees of incidence instead of 50-65.
/// 6: random views from 8-75 degrees of elevation instead of 20-75.
pub const GENERATOR_VERSION: u32 = 6;

/// The ten object categories, in class-id order.
pub const CLASSES: [&str; 10] = [
    "apple",
    "banana",
    "bowl",
    "cap",
    "cereal_box",
    "coffee_mug",
    "comb",
    "food_can",
    "scissors",
    "soda_can",
];

/// Index of `name` in [`CLASSES`].
pub fn class_id(name: &str) -> Option<i32> {
    CLASSES.iter().position(|c| *c == name).map(|i| i as i32)
}

/// Why a synthetic dataset could not be made.
#[derive(Debug, Error)]
pub enum SynthError {
    #[error("{path}: {source}")]
    Io {
        path: std::path::PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: png: {reason}")]
    Png {
        path: std::path::PathBuf,
        reason: String,
    },
    #[error("scene config: {0}")]
    Config(String),
    #[error("mat file: {0}")]
    Mat(String),
}

/// What to render.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneConfig {
    pub width: u32,
    pub height: u32,
    /// Allowed classes by name; empty means all of [`CLASSES`].
    pub classes: Vec<String>,
    pub min_objects: usize,
    pub max_objects: usize,
    /// Apply the Kinect v1 model (else exact depth, rounded to mm).
    pub noise: bool,
    pub noise_params: NoiseParams,
    /// Fraction of frames with a random elevation instead of 30/45/60 degrees.
    pub random_view_fraction: f64,
    /// Camera distance range to the look-at point, metres.
    pub distance_m: (f64, f64),
    /// Every frame's elevation drawn in this range, degrees (video 5), instead of the
    /// Washington mix above; `None` (the default) keeps the mix.
    pub elevation_deg: Option<(f64, f64)>,
    /// Valid sensor range, metres; depths outside are 0.
    pub range_m: (f64, f64),
    /// Objects with fewer visible pixels than this (at 640x480; scaled by area) are removed.
    pub min_visible_px: u32,
    /// Each object's chance to be drawn where the image's edge cuts it (at least 40 % of its
    /// projected box still in view), as a moving camera sees objects come and go; views
    /// with no such place on the table place it whole, so about half of this share ends up
    /// cut (9 % of objects at 0.15; Scenes v1 desk_1: 12 of the 92 labelled objects of its
    /// odd frames touch the edge). 0 by default, and then nothing is drawn for it, so the
    /// default renders as before the option (`synthetic:SEED?cut=F` sets it). Not the
    /// default because training on it did not pay: in the scenes must-show recipe, objects
    /// of `synthetic:9?frames=150&cut=1` were named 0.907 against 0.864, but the five Scenes
    /// classes alone 0.903 either way; desk_1 without scene data in training, S = 1-8, was
    /// named 0.951 on average (0.910-0.966) against 0.941 (0.831-0.978) with the same
    /// extra draw and no cut objects, and 0.969 on the unchanged stream (S = 1-4).
    pub edge_cut_fraction: f64,
    /// Objects stand close (`synthetic:SEED?close=G`): each object after the first is
    /// tried first beside one already placed, its footprint (the disc of its largest
    /// half-extent, not of its corner: exact for the round objects, a box's corners can reach
    /// past it) G to G + 2 cm (m) from the other's, as on a cluttered real table. `None` (the default) draws nothing for it: footprints are the corner
    /// discs, 1 cm apart at least, and the default renders as before the option.
    pub close_gap_m: Option<f64>,
}

impl Default for SceneConfig {
    fn default() -> Self {
        SceneConfig {
            width: 640,
            height: 480,
            classes: Vec::new(),
            min_objects: 1,
            max_objects: 6,
            noise: true,
            noise_params: NoiseParams::default(),
            random_view_fraction: 0.25,
            distance_m: (0.6, 1.5),
            elevation_deg: None,
            range_m: (0.5, 4.0),
            min_visible_px: 100,
            edge_cut_fraction: 0.0,
            close_gap_m: None,
        }
    }
}

impl SceneConfig {
    /// Checks sizes, counts and class names.
    pub fn validate(&self) -> Result<(), SynthError> {
        if self.width < 16 || self.height < 16 || self.width > 8192 || self.height > 8192 {
            return Err(SynthError::Config(format!(
                "frame size {}x{} out of range 16..=8192",
                self.width, self.height
            )));
        }
        if self.min_objects > self.max_objects || self.max_objects > 32 {
            return Err(SynthError::Config(format!(
                "objects {}..={} (need min <= max <= 32)",
                self.min_objects, self.max_objects
            )));
        }
        if let Some(bad) = self.classes.iter().find(|c| class_id(c).is_none()) {
            return Err(SynthError::Config(format!(
                "unknown class `{bad}` (known: {})",
                CLASSES.join(", ")
            )));
        }
        let (a, b) = self.distance_m;
        if !(a >= 0.3 && a <= b && b <= 3.0) {
            return Err(SynthError::Config(format!(
                "distance {a}..{b} m not in 0.3..=3"
            )));
        }
        if let Some((a, b)) = self.elevation_deg
            && !(a >= 5.0 && a <= b && b <= 89.0)
        {
            return Err(SynthError::Config(format!(
                "elevation {a}..{b} degrees not in 5..=89"
            )));
        }
        if !(0.0..=1.0).contains(&self.edge_cut_fraction) {
            return Err(SynthError::Config(format!(
                "edge cut fraction {} not in 0..=1",
                self.edge_cut_fraction
            )));
        }
        if let Some(g) = self.close_gap_m
            && !(0.0..=0.5).contains(&g)
        {
            return Err(SynthError::Config(format!(
                "close gap {g} m not in 0..=0.5"
            )));
        }
        Ok(())
    }

    fn class_ids(&self) -> Vec<usize> {
        let ids: Vec<usize> = self
            .classes
            .iter()
            .filter_map(|c| class_id(c))
            .map(|i| i as usize)
            .collect();
        if ids.is_empty() {
            (0..10).collect()
        } else {
            ids
        }
    }
}

/// One object of a frame.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthObject {
    /// Label in [`SynthFrame::instance`], 1-based.
    pub instance: u16,
    pub class_id: i32,
    pub class_name: String,
    /// Box of the pixels where this object is the nearest surface (valid reading or not).
    pub bbox: PixelBox,
    /// Centre of the object's bounding box, camera frame, metres.
    pub center: [f32; 3],
    /// Extents of the bounding box along the object's x (length), y, z (table normal), metres.
    pub size: [f32; 3],
    /// Rotation about the table normal, radians, in the table's frame.
    pub yaw: f32,
    /// Pixels of `bbox` labelled with this instance.
    pub pixel_count: u32,
    /// Object to camera rotation (rows): a camera point is `center + rotation * q` with
    /// `q` in `[-size/2, size/2]` for every point of the object.
    pub rotation: [[f64; 3]; 3],
    pub center_f64: [f64; 3],
}

/// Kind of a scene plane.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlaneKind {
    Floor,
    Table,
    Wall,
}

impl PlaneKind {
    pub fn name(&self) -> &'static str {
        match self {
            PlaneKind::Floor => "floor",
            PlaneKind::Table => "table",
            PlaneKind::Wall => "wall",
        }
    }
}

/// A plane of the scene, `n . p + d = 0` in the camera frame (metres), unit `n` towards the
/// camera (so `d > 0`).
#[derive(Debug, Clone, PartialEq)]
pub struct SynthPlane {
    pub kind: PlaneKind,
    pub coeffs: [f64; 4],
    /// Pixels where this plane is the nearest surface (the table: its top face only).
    pub pixel_count: u32,
}

/// The viewpoint of a frame.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthCamera {
    /// Elevation above the table plane, degrees.
    pub elevation_deg: f64,
    pub azimuth_deg: f64,
    pub distance_m: f64,
    pub roll_deg: f64,
    /// Washington video number: 1, 2, 4 for 30, 45, 60 degrees; 5 for a random elevation.
    pub video: u8,
}

/// A rendered frame with its ground truth.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthFrame {
    pub width: u32,
    pub height: u32,
    pub intrinsics: Intrinsics,
    /// Metres per depth count (0.001).
    pub depth_unit_m: f64,
    /// Depth in mm, row-major, 0 = invalid.
    pub depth: Vec<u16>,
    /// 0 = no object, else [`SynthObject::instance`].
    pub instance: Vec<u16>,
    pub objects: Vec<SynthObject>,
    /// Floor, walls, then the table.
    pub planes: Vec<SynthPlane>,
    /// 0 = not a plane (object, table edge or leg, nothing), else index into `planes` + 1.
    pub plane_label: Vec<u8>,
    pub camera: SynthCamera,
}

/// The 32-byte ChaCha8 seed of frame `index` of stream `seed` (SplitMix64 chain).
pub fn frame_seed(seed: u64, index: u64) -> [u8; 32] {
    fn splitmix(x: &mut u64) -> u64 {
        *x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = *x;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    let mut s = seed;
    let a = splitmix(&mut s);
    let mut st = a ^ index.wrapping_mul(0xD6E8_FEB8_6659_FD93);
    let mut out = [0u8; 32];
    for k in 0..4 {
        out[k * 8..k * 8 + 8].copy_from_slice(&splitmix(&mut st).to_le_bytes());
    }
    out
}

/// Renders frame `index` of the stream `seed`.
pub fn render(seed: u64, index: u64, cfg: &SceneConfig) -> SynthFrame {
    let key = frame_seed(seed, index);
    let mut rng = ChaCha8Rng::from_seed(key);
    let (w, h) = (cfg.width.clamp(16, 8192), cfg.height.clamp(16, 8192));
    let k = Intrinsics::WASHINGTON.scaled(w as f64 / 640.0, h as f64 / 480.0);
    let cam = scene::Cam {
        fx: k.fx,
        fy: k.fy,
        cx: k.cx,
        cy: k.cy,
        w: w as usize,
        h: h as usize,
    };
    let mut cfg_n = cfg.clone();
    cfg_n.max_objects = cfg.max_objects.min(32);
    cfg_n.min_objects = cfg.min_objects.min(cfg_n.max_objects);
    let classes = cfg_n.class_ids();
    let min_px = ((cfg.min_visible_px as u64 * w as u64 * h as u64) / (640 * 480)).max(1);
    let mut attempt = 0;
    let (scene, z, inst, lab) = loop {
        let mut sc = scene::sample(&mut rng, &cfg_n, &classes, &cam);
        let (z, inst, lab) = loop {
            let (z, inst, lab) = scene::raycast(&sc, &cam);
            let mut counts = vec![0u64; sc.objects.len() + 1];
            for &i in &inst {
                counts[i as usize] += 1;
            }
            let before = sc.objects.len();
            let mut k = 0;
            sc.objects.retain(|_| {
                k += 1;
                counts[k] >= min_px
            });
            if sc.objects.len() == before {
                break (z, inst, lab);
            }
        };
        attempt += 1;
        if sc.objects.len() >= cfg_n.min_objects || attempt >= 10 {
            break (sc, z, inst, lab);
        }
    };
    let mut zn = z;
    if cfg.noise {
        // Each object's grazing limit, from a stream of its own so that the other noise
        // draws do not depend on it.
        let mut grng = ChaCha8Rng::from_seed(key);
        grng.set_stream(2);
        let max_cos: Vec<f64> = scene
            .objects
            .iter()
            .map(|o| {
                let [lo, hi] = objects::GRAZING_COS[o.class.min(9)];
                scene::uni(&mut grng, lo, hi)
            })
            .collect();
        let (ray_u, ray_v) = cam.ray_tables();
        noise::grazing_loss(&mut zn, &inst, cam.w, cam.h, &ray_u, &ray_v, &max_cos);
        let mut nrng = ChaCha8Rng::from_seed(key);
        nrng.set_stream(1);
        noise::apply(&mut zn, cam.w, cam.h, &cfg.noise_params, &mut nrng);
    }
    let (lo, hi) = cfg.range_m;
    let depth: Vec<u16> = zn
        .iter()
        .map(|&d| {
            if d >= lo && d <= hi && d > 0.0 {
                (d * 1000.0).round().min(65535.0) as u16
            } else {
                0
            }
        })
        .collect();
    let mut objects: Vec<SynthObject> = scene
        .objects
        .iter()
        .enumerate()
        .map(|(i, o)| {
            let size = geom::sub(o.solid.hi, o.solid.lo);
            SynthObject {
                instance: i as u16 + 1,
                class_id: o.class as i32,
                class_name: CLASSES[o.class].to_string(),
                bbox: PixelBox {
                    x0: w,
                    y0: h,
                    x1: 0,
                    y1: 0,
                },
                center: [o.center[0] as f32, o.center[1] as f32, o.center[2] as f32],
                size: [size[0] as f32, size[1] as f32, size[2] as f32],
                yaw: o.yaw as f32,
                pixel_count: 0,
                rotation: o.rotation,
                center_f64: o.center,
            }
        })
        .collect();
    let mut planes: Vec<SynthPlane> = scene
        .planes
        .iter()
        .map(|(kind, n, d)| (*kind, *n, *d))
        .chain(std::iter::once((
            PlaneKind::Table,
            scene.table_plane.0,
            scene.table_plane.1,
        )))
        .map(|(kind, n, d)| SynthPlane {
            kind,
            coeffs: [n[0], n[1], n[2], d],
            pixel_count: 0,
        })
        .collect();
    for v in 0..h {
        for u in 0..w {
            let i = (v * w + u) as usize;
            if let Some(o) = objects.get_mut((inst[i] as usize).wrapping_sub(1)) {
                o.pixel_count += 1;
                o.bbox.x0 = o.bbox.x0.min(u);
                o.bbox.y0 = o.bbox.y0.min(v);
                o.bbox.x1 = o.bbox.x1.max(u + 1);
                o.bbox.y1 = o.bbox.y1.max(v + 1);
            }
            if let Some(p) = planes.get_mut((lab[i] as usize).wrapping_sub(1)) {
                p.pixel_count += 1;
            }
        }
    }
    for o in objects.iter_mut().filter(|o| o.pixel_count == 0) {
        o.bbox = PixelBox::default();
    }
    SynthFrame {
        width: w,
        height: h,
        intrinsics: k,
        depth_unit_m: 0.001,
        depth,
        instance: inst,
        objects,
        planes,
        plane_label: lab,
        camera: SynthCamera {
            elevation_deg: scene.elevation,
            azimuth_deg: scene.azimuth,
            distance_m: scene.distance,
            roll_deg: scene.roll,
            video: scene.video,
        },
    }
}
