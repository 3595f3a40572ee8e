//! Writes synthetic frames in the Washington RGB-D Object (crops) or Scenes (full frames +
//! `.mat` boxes) layouts, so the real-data readers load them unchanged.

use crate::mat::{MatBox, write_bboxes};
use crate::{SceneConfig, SynthError, SynthFrame, render};
use std::path::{Path, PathBuf};

/// Frames per synthetic scene folder (`synthetic_<seed>_<k>`), and per object instance number.
pub const FRAMES_PER_SCENE: usize = 50;
/// Pixels added on every side of an object's box to make its crop.
pub const CROP_MARGIN: u32 = 10;

/// Which real layout to imitate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// `<category>/<category>_<instance>/<category>_<instance>_<video>_<frame>_{depthcrop,maskcrop}.png`
    /// and `_loc.txt`, one crop per visible object.
    WashingtonObject,
    /// `<scene>/<scene>_<n>_depth.png` plus `<scene>.mat` (`bboxes`) and `boxes.json`.
    WashingtonScenes,
}

impl Layout {
    pub fn name(&self) -> &'static str {
        match self {
            Layout::WashingtonObject => "washington-object",
            Layout::WashingtonScenes => "washington-scenes",
        }
    }
}

impl std::str::FromStr for Layout {
    type Err = SynthError;
    fn from_str(s: &str) -> Result<Self, SynthError> {
        match s {
            "washington-object" => Ok(Layout::WashingtonObject),
            "washington-scenes" => Ok(Layout::WashingtonScenes),
            _ => Err(SynthError::Config(format!(
                "unknown layout `{s}` (washington-object, washington-scenes)"
            ))),
        }
    }
}

/// What [`write_dataset`] wrote.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct DatasetSummary {
    pub layout: &'static str,
    pub frames: usize,
    /// Boxes (scenes) or crops (object) written.
    pub objects: usize,
    /// Files written, relative to `out`, in writing order.
    pub files: Vec<PathBuf>,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> SynthError + '_ {
    move |source| SynthError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn mkdir(p: &Path) -> Result<(), SynthError> {
    std::fs::create_dir_all(p).map_err(io(p))
}

fn write_file(p: &Path, bytes: &[u8]) -> Result<(), SynthError> {
    std::fs::write(p, bytes).map_err(io(p))
}

/// 16-bit grayscale PNG (millimetres).
pub fn write_png16(p: &Path, w: u32, h: u32, data: &[u16]) -> Result<(), SynthError> {
    let img = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(w, h, data.to_vec())
        .ok_or_else(|| SynthError::Png {
            path: p.to_path_buf(),
            reason: format!("{} values for {w}x{h}", data.len()),
        })?;
    img.save_with_format(p, image::ImageFormat::Png)
        .map_err(|e| SynthError::Png {
            path: p.to_path_buf(),
            reason: e.to_string(),
        })
}

/// 1-bit grayscale PNG (1 = set), as the real `_maskcrop.png` files. The `image` crate cannot
/// write 1-bit PNGs, so this uses its `png` dependency directly.
pub fn write_png1(p: &Path, w: u32, h: u32, bits: &[bool]) -> Result<(), SynthError> {
    let stride = (w as usize).div_ceil(8);
    let mut packed = vec![0u8; stride * h as usize];
    for (i, &b) in bits.iter().enumerate().take(w as usize * h as usize) {
        if b {
            let (y, x) = (i / w as usize, i % w as usize);
            packed[y * stride + x / 8] |= 0x80 >> (x % 8);
        }
    }
    let perr = |e: png::EncodingError| SynthError::Png {
        path: p.to_path_buf(),
        reason: e.to_string(),
    };
    let mut buf = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut buf, w, h);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::One);
        let mut wr = enc.write_header().map_err(perr)?;
        wr.write_image_data(&packed).map_err(perr)?;
        wr.finish().map_err(perr)?;
    }
    write_file(p, &buf)
}

#[derive(serde::Serialize)]
struct JsonBox {
    category: String,
    instance: u32,
    top: u32,
    bottom: u32,
    left: u32,
    right: u32,
    pixel_count: u32,
    center_m: [f32; 3],
    size_m: [f32; 3],
    yaw_rad: f32,
}

#[derive(serde::Serialize)]
struct JsonFrame {
    frame: usize,
    depth: String,
    elevation_deg: f64,
    distance_m: f64,
    planes: Vec<(&'static str, [f64; 4])>,
    boxes: Vec<JsonBox>,
}

#[derive(serde::Serialize)]
struct JsonScene {
    scene: String,
    mat: String,
    frames: Vec<JsonFrame>,
}

#[derive(serde::Serialize)]
struct JsonRoot {
    seed: u64,
    intrinsics: [f64; 4],
    depth_unit_m: f64,
    note: &'static str,
    scenes: Vec<JsonScene>,
}

/// Renders `frames` frames of stream `seed` into `out` in `layout`. The tree is a pure
/// function of the arguments (byte-identical on every run).
pub fn write_dataset(
    seed: u64,
    frames: usize,
    out: &Path,
    layout: Layout,
    cfg: &SceneConfig,
) -> Result<DatasetSummary, SynthError> {
    cfg.validate()?;
    mkdir(out)?;
    let mut summary = DatasetSummary {
        layout: layout.name(),
        frames,
        objects: 0,
        files: Vec::new(),
    };
    match layout {
        Layout::WashingtonScenes => write_scenes(seed, frames, out, cfg, &mut summary)?,
        Layout::WashingtonObject => write_objects(seed, frames, out, cfg, &mut summary)?,
    }
    Ok(summary)
}

fn write_scenes(
    seed: u64,
    frames: usize,
    out: &Path,
    cfg: &SceneConfig,
    summary: &mut DatasetSummary,
) -> Result<(), SynthError> {
    let mut scenes = Vec::new();
    let mut intr = [0.0; 4];
    for s in 0..frames.div_ceil(FRAMES_PER_SCENE) {
        let scene = format!("synthetic_{seed}_{}", s + 1);
        let dir = out.join(&scene);
        mkdir(&dir)?;
        let lo = s * FRAMES_PER_SCENE;
        let hi = (lo + FRAMES_PER_SCENE).min(frames);
        let mut mat_frames = Vec::new();
        let mut json_frames = Vec::new();
        for i in lo..hi {
            let f: SynthFrame = render(seed, i as u64, cfg);
            let n = i - lo + 1;
            let name = format!("{scene}_{n}_depth.png");
            write_png16(&dir.join(&name), f.width, f.height, &f.depth)?;
            let rel = PathBuf::from(&scene).join(&name);
            summary.files.push(rel.clone());
            let visible = || f.objects.iter().filter(|o| o.pixel_count > 0);
            mat_frames.push(
                visible()
                    .map(|o| MatBox {
                        category: o.class_name.clone(),
                        instance: o.instance as f64,
                        top: o.bbox.y0 as f64 + 1.0,
                        bottom: o.bbox.y1 as f64,
                        left: o.bbox.x0 as f64 + 1.0,
                        right: o.bbox.x1 as f64,
                    })
                    .collect::<Vec<_>>(),
            );
            let boxes: Vec<JsonBox> = visible()
                .map(|o| JsonBox {
                    category: o.class_name.clone(),
                    instance: o.instance as u32,
                    top: o.bbox.y0 + 1,
                    bottom: o.bbox.y1,
                    left: o.bbox.x0 + 1,
                    right: o.bbox.x1,
                    pixel_count: o.pixel_count,
                    center_m: o.center,
                    size_m: o.size,
                    yaw_rad: o.yaw,
                })
                .collect();
            summary.objects += boxes.len();
            json_frames.push(JsonFrame {
                frame: n,
                depth: format!("{scene}/{name}"),
                elevation_deg: f.camera.elevation_deg,
                distance_m: f.camera.distance_m,
                planes: f.planes.iter().map(|p| (p.kind.name(), p.coeffs)).collect(),
                boxes,
            });
            intr = [
                f.intrinsics.fx,
                f.intrinsics.fy,
                f.intrinsics.cx,
                f.intrinsics.cy,
            ];
        }
        let mat = format!("{scene}.mat");
        write_file(&out.join(&mat), &write_bboxes(&mat_frames))?;
        summary.files.push(PathBuf::from(&mat));
        scenes.push(JsonScene {
            scene,
            mat,
            frames: json_frames,
        });
    }
    let root = JsonRoot {
        seed,
        intrinsics: intr,
        depth_unit_m: 0.001,
        note: "top, bottom, left, right: 1-based inclusive pixels, as in the .mat files; \
               planes: n.p + d = 0 in the camera frame, metres",
        scenes,
    };
    let json = serde_json::to_vec_pretty(&root).map_err(|e| SynthError::Config(e.to_string()))?;
    write_file(&out.join("boxes.json"), &json)?;
    summary.files.push(PathBuf::from("boxes.json"));
    Ok(())
}

fn write_objects(
    seed: u64,
    frames: usize,
    out: &Path,
    cfg: &SceneConfig,
    summary: &mut DatasetSummary,
) -> Result<(), SynthError> {
    // Frame counters per (class, instance, video), in frame order: a Vec, not a HashMap, so
    // nothing depends on hash order.
    let mut counters: Vec<((i32, usize, u8), u32)> = Vec::new();
    for i in 0..frames {
        let f = render(seed, i as u64, cfg);
        let inst_no = i / FRAMES_PER_SCENE + 1;
        let video = f.camera.video;
        for o in &f.objects {
            if o.pixel_count == 0 {
                continue;
            }
            let key = (o.class_id, inst_no, video);
            let n = match counters.iter_mut().find(|(k, _)| *k == key) {
                Some((_, n)) => {
                    *n += 1;
                    *n
                }
                None => {
                    counters.push((key, 1));
                    1
                }
            };
            let x0 = o.bbox.x0.saturating_sub(CROP_MARGIN);
            let y0 = o.bbox.y0.saturating_sub(CROP_MARGIN);
            let x1 = (o.bbox.x1 + CROP_MARGIN).min(f.width);
            let y1 = (o.bbox.y1 + CROP_MARGIN).min(f.height);
            let (cw, ch) = (x1 - x0, y1 - y0);
            let mut depth = Vec::with_capacity((cw * ch) as usize);
            let mut mask = Vec::with_capacity((cw * ch) as usize);
            for y in y0..y1 {
                for x in x0..x1 {
                    let j = (y * f.width + x) as usize;
                    depth.push(f.depth[j]);
                    mask.push(f.instance[j] == o.instance);
                }
            }
            let cat = &o.class_name;
            let rel_dir = PathBuf::from(cat).join(format!("{cat}_{inst_no}"));
            let dir = out.join(&rel_dir);
            mkdir(&dir)?;
            let stem = format!("{cat}_{inst_no}_{video}_{n}");
            let dname = format!("{stem}_depthcrop.png");
            let mname = format!("{stem}_maskcrop.png");
            let lname = format!("{stem}_loc.txt");
            write_png16(&dir.join(&dname), cw, ch, &depth)?;
            write_png1(&dir.join(&mname), cw, ch, &mask)?;
            write_file(
                &dir.join(&lname),
                format!("{},{}\n", x0 + 1, y0 + 1).as_bytes(),
            )?;
            for nm in [dname, mname, lname] {
                summary.files.push(rel_dir.join(nm));
            }
            summary.objects += 1;
        }
    }
    Ok(())
}
