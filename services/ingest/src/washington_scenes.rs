//! `washington-scenes:DIR`: UW RGB-D Scenes.
//!
//! v1: `<scene>_<n>_depth.png` (millimetres) with `<scene>.mat` in the same folder or one
//! above it (also when that is above `DIR`, so `DIR` may be the sequence folder); the file's
//! `bboxes` is a 1xN cell, entry `n` (1-based) a struct array of `category, instance, top,
//! bottom, left, right` (1-based, inclusive pixel bounds).
//! v2: `NNNNN-depth.png` in 0.1 mm units, no boxes.

use crate::mat::{self, MatValue};
use crate::util::{
    FrameParts, ListSource, check_options, file_name, safe_stem, spec_err, unit_override,
    walk_files,
};
use crate::{
    FrameMeta, GroundTruth, Source, SourceError, SourceOptions, SourceSpec, TruthObject, depth_io,
};
use depthflow_contract::{Intrinsics, PixelBox};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Metres per count of RGB-D Scenes v2 depth PNGs.
pub const V2_DEPTH_UNIT_M: f64 = 0.0001;

/// One box as the `.mat` file gives it (1-based, inclusive).
#[derive(Debug, Clone, PartialEq)]
pub struct SceneBox {
    pub category: String,
    pub instance: u32,
    pub top: i64,
    pub bottom: i64,
    pub left: i64,
    pub right: i64,
}

impl SceneBox {
    /// The 0-based end-exclusive box, clipped to the frame; `None` when inverted or outside.
    pub fn pixel_box(&self, width: u32, height: u32) -> Option<PixelBox> {
        let clip = |v: i64, max: u32| v.clamp(0, max as i64) as u32;
        let b = PixelBox {
            x0: clip(self.left - 1, width),
            y0: clip(self.top - 1, height),
            x1: clip(self.right, width),
            y1: clip(self.bottom, height),
        };
        (b.x1 > b.x0 && b.y1 > b.y0).then_some(b)
    }

    pub fn instance_name(&self) -> String {
        format!("{}_{}", self.category, self.instance)
    }
}

/// Boxes per frame (index 0 = frame 1), or why the file could not be read.
type SceneBoxes = Arc<Result<Vec<Vec<SceneBox>>, SourceError>>;

/// Reads `bboxes` from a Scenes v1 `.mat` file.
pub fn read_scene_boxes(path: &Path) -> Result<Vec<Vec<SceneBox>>, SourceError> {
    let bytes = std::fs::read(path).map_err(|source| SourceError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_scene_boxes(&bytes).map_err(|reason| SourceError::File {
        path: path.to_path_buf(),
        reason,
    })
}

/// [`read_scene_boxes`] on the file's bytes; the error is the reason alone.
pub fn parse_scene_boxes(bytes: &[u8]) -> Result<Vec<Vec<SceneBox>>, String> {
    let v = mat::read_variable(bytes, "bboxes").map_err(|e| e.to_string())?;
    let MatValue::Cell { items, .. } = v else {
        return Err("`bboxes` is not a cell array".into());
    };
    items
        .iter()
        .enumerate()
        .map(|(i, item)| frame_boxes(item).map_err(|r| format!("bboxes{{{}}}: {r}", i + 1)))
        .collect()
}

fn frame_boxes(item: &MatValue) -> Result<Vec<SceneBox>, String> {
    if item.is_empty() {
        return Ok(Vec::new());
    }
    if !matches!(item, MatValue::Struct { .. }) {
        return Err("not a struct array".into());
    }
    (0..item.len())
        .map(|i| {
            let get = |f: &str| {
                item.field(i, f)
                    .ok_or_else(|| format!("box {}: no field `{f}`", i + 1))
            };
            let num = |f: &str| -> Result<i64, String> {
                let v = get(f)?
                    .as_f64()
                    .ok_or_else(|| format!("box {}: `{f}` is not a number", i + 1))?;
                if !v.is_finite() || v.abs() > 1e9 {
                    return Err(format!("box {}: `{f}` = {v}", i + 1));
                }
                Ok(v.round() as i64)
            };
            let category = get("category")?
                .as_str()
                .ok_or_else(|| format!("box {}: `category` is not text", i + 1))?
                .to_string();
            let instance = u32::try_from(num("instance")?)
                .map_err(|_| format!("box {}: negative instance", i + 1))?;
            Ok(SceneBox {
                category,
                instance,
                top: num("top")?,
                bottom: num("bottom")?,
                left: num("left")?,
                right: num("right")?,
            })
        })
        .collect()
}

enum Kind {
    V1 {
        n: u32,
        boxes: Option<SceneBoxes>,
    },
    V2 {
        n: u32,
    },
    /// A `*_depth.png` / `*-depth.png` whose name is neither layout's: reported and counted
    /// when reached, not left out silently.
    Misnamed,
}

struct Entry {
    path: PathBuf,
    stem: String,
    kind: Kind,
}

/// `desk_1_3_depth.png` -> (`desk_1`, 3).
fn v1_name(name: &str) -> Option<(&str, u32)> {
    let base = name.strip_suffix("_depth.png")?;
    let (scene, n) = base.rsplit_once('_')?;
    if scene.is_empty() {
        return None;
    }
    Some((scene, n.parse().ok()?))
}

/// `00620-depth.png` -> 620.
fn v2_name(name: &str) -> Option<u32> {
    let base = name.strip_suffix("-depth.png")?;
    if base.is_empty() || !base.bytes().all(|c| c.is_ascii_digit()) {
        return None;
    }
    base.parse().ok()
}

pub fn open(spec: &SourceSpec, opts: &SourceOptions) -> Result<Box<dyn Source>, SourceError> {
    check_options(spec, &[])?;
    let unit_override = unit_override(spec, opts)?;
    let root = Path::new(&spec.path);
    if !root.is_dir() {
        return Err(spec_err(spec, "not a directory"));
    }
    let files = walk_files(root)?;
    let mut scenes: BTreeMap<PathBuf, SceneBoxes> = BTreeMap::new();
    let mut entries = Vec::new();
    let mut missing = std::collections::BTreeSet::new();
    for path in &files {
        let name = file_name(path);
        let dir = path.parent().unwrap_or(root);
        if let Some((scene, n)) = v1_name(&name) {
            // The scene's .mat beside the frames or in a folder above, up to one above the
            // root: the dataset keeps `desk/desk_1.mat` beside `desk/desk_1/`, and a user
            // may well point at the sequence folder itself.
            let top = root.parent().unwrap_or(root);
            let mat = dir
                .ancestors()
                .take_while(|a| a.starts_with(top))
                .map(|a| a.join(format!("{scene}.mat")))
                .find(|p| p.is_file());
            let boxes = mat.map(|m| {
                scenes
                    .entry(m.clone())
                    .or_insert_with(|| Arc::new(read_scene_boxes(&m)))
                    .clone()
            });
            if boxes.is_none() && missing.insert(scene.to_string()) {
                tracing::warn!(
                    path = %path.display(),
                    "no {scene}.mat beside or above the frame: the scene's frames have no boxes"
                );
            }
            entries.push(Entry {
                path: path.clone(),
                stem: safe_stem(&format!("{scene}_{n}")),
                kind: Kind::V1 { n, boxes },
            });
        } else if let Some(n) = v2_name(&name) {
            // v2 frame numbers repeat across scenes: prefix the folder path below the root
            let rel = dir.strip_prefix(root).unwrap_or(Path::new(""));
            let prefix: Vec<String> = rel
                .components()
                .map(|c| c.as_os_str().to_string_lossy().into_owned())
                .collect();
            let base = name.trim_end_matches("-depth.png");
            let stem = if prefix.is_empty() {
                base.to_string()
            } else {
                format!("{}_{base}", prefix.join("_"))
            };
            entries.push(Entry {
                path: path.clone(),
                stem: safe_stem(&stem),
                kind: Kind::V2 { n },
            });
        } else if name.ends_with("_depth.png") || name.ends_with("-depth.png") {
            entries.push(Entry {
                path: path.clone(),
                stem: String::new(),
                kind: Kind::Misnamed,
            });
        }
    }
    if entries.is_empty() {
        return Err(spec_err(
            spec,
            "no <scene>_<n>_depth.png (v1) or NNNNN-depth.png (v2) frames found",
        ));
    }
    Ok(Box::new(ListSource::new(entries, move |e: &Entry| {
        let misnamed = || SourceError::File {
            path: e.path.clone(),
            reason: "depth file name is neither <scene>_<n>_depth.png (v1) nor NNNNN-depth.png \
                     (v2)"
                .into(),
        };
        if matches!(e.kind, Kind::Misnamed) {
            return Err(misnamed());
        }
        let (width, height, depth) = depth_io::load_depth_png(&e.path)?;
        let (frame, unit, truth) = match &e.kind {
            Kind::Misnamed => return Err(misnamed()),
            Kind::V2 { n } => (*n, V2_DEPTH_UNIT_M, None),
            Kind::V1 { n, boxes } => {
                let truth = match boxes.as_deref() {
                    None => None,
                    Some(Err(err)) => {
                        return Err(SourceError::Other(format!(
                            "{}: boxes unavailable: {err}",
                            e.path.display()
                        )));
                    }
                    Some(Ok(all)) => {
                        let idx = (*n as usize).checked_sub(1);
                        let Some(list) = idx.and_then(|i| all.get(i)) else {
                            return Err(SourceError::File {
                                path: e.path.clone(),
                                reason: format!(
                                    "frame {n} has no entry in bboxes ({} entries)",
                                    all.len()
                                ),
                            });
                        };
                        let objects = list
                            .iter()
                            .filter_map(|b| {
                                let bbox = b.pixel_box(width, height);
                                if bbox.is_none() {
                                    tracing::warn!(path = %e.path.display(), ?b, "box outside the frame; dropped");
                                }
                                Some(TruthObject {
                                    instance: 0,
                                    class_name: b.category.clone(),
                                    instance_name: Some(b.instance_name()),
                                    bbox: bbox?,
                                    center: None,
                                    size: None,
                                    yaw: None,
                                })
                            })
                            .collect();
                        Some(GroundTruth {
                            instance: None,
                            objects,
                            planes: Vec::new(),
                        })
                    }
                };
                (*n, 0.001, truth)
            }
        };
        Ok(FrameParts {
            stem: e.stem.clone(),
            width,
            height,
            intrinsics: Intrinsics::WASHINGTON,
            depth_unit_m: unit_override.unwrap_or(unit),
            depth,
            meta: FrameMeta {
                frame: Some(frame),
                path: Some(e.path.clone()),
                ..FrameMeta::default()
            },
            truth,
        }
        .into_frame())
    })))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mat::tests as w;
    use crate::open as open_spec;
    use std::collections::BTreeSet;

    fn boxes_file() -> Vec<u8> {
        let fields = ["category", "instance", "top", "bottom", "left", "right"];
        let b = |c: &str, i: u8, t: u8, bo: u8, l: u8, r: u8| {
            vec![
                w::chars(c),
                w::small_u8(i),
                w::small_u8(t),
                w::small_u8(bo),
                w::small_u8(l),
                w::small_u8(r),
            ]
        };
        let f1 = w::structs(
            &fields,
            &[b("cap", 4, 1, 2, 1, 3), b("soda_can", 6, 2, 9, 3, 200)],
        );
        let f3 = w::structs(&fields, &[b("cap", 4, 5, 4, 1, 1)]); // inverted: dropped
        w::file(&[w::cell("bboxes", &[f1, w::empty(), f3])], true)
    }

    #[test]
    fn generated_v1_and_v2() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        std::fs::create_dir_all(d.join("s_1")).unwrap();
        std::fs::create_dir_all(d.join("v2/scene_01")).unwrap();
        std::fs::write(d.join("s_1.mat"), boxes_file()).unwrap();
        for n in [1, 3, 4] {
            depth_io::write_depth_png(
                &d.join(format!("s_1/s_1_{n}_depth.png")),
                4,
                10,
                &[1000; 40],
            )
            .unwrap();
        }
        depth_io::write_depth_png(&d.join("v2/scene_01/00001-depth.png"), 2, 2, &[10000; 4])
            .unwrap();
        let mut s = open_spec(
            &format!("washington-scenes:{}", d.display()),
            &SourceOptions::default(),
        )
        .unwrap();
        assert_eq!(s.len_hint(), Some(4));
        let f = s.next_frame().unwrap().unwrap();
        assert_eq!(f.header.stem(), "s_1_1");
        let t = f.truth.unwrap();
        assert_eq!(t.objects.len(), 2);
        assert_eq!(
            t.objects[0].bbox,
            PixelBox {
                x0: 0,
                y0: 0,
                x1: 3,
                y1: 2
            }
        );
        assert_eq!(t.objects[0].instance_name.as_deref(), Some("cap_4"));
        // clipped to the 4x10 frame
        assert_eq!(
            t.objects[1].bbox,
            PixelBox {
                x0: 2,
                y0: 1,
                x1: 4,
                y1: 9
            }
        );
        let f = s.next_frame().unwrap().unwrap();
        assert_eq!(f.header.stem(), "s_1_3");
        assert!(f.truth.unwrap().objects.is_empty());
        let e = s.next_frame().unwrap().unwrap_err().to_string();
        assert!(
            e.contains("s_1_4_depth.png") && e.contains("no entry"),
            "{e}"
        );
        let f = s.next_frame().unwrap().unwrap();
        assert_eq!(f.header.stem(), "v2_scene_01_00001");
        assert_eq!(f.header.depth_unit_m, 0.0001);
        assert!(f.truth.is_none());
        assert!(s.next_frame().is_none());

        // a corrupt .mat: every frame of the scene names it, the source still opens
        let bytes = boxes_file();
        std::fs::write(d.join("s_1.mat"), &bytes[..bytes.len() - 20]).unwrap();
        let mut s = open_spec(
            &format!("washington-scenes:{}", d.display()),
            &SourceOptions::default(),
        )
        .unwrap();
        let e = s.next_frame().unwrap().unwrap_err().to_string();
        assert!(e.contains("s_1.mat"), "{e}");

        // the sequence folder itself as DIR: its .mat is one above it, as in the dataset
        std::fs::write(d.join("s_1.mat"), boxes_file()).unwrap();
        let mut s = open_spec(
            &format!("washington-scenes:{}", d.join("s_1").display()),
            &SourceOptions::default(),
        )
        .unwrap();
        assert_eq!(s.len_hint(), Some(3));
        let f = s.next_frame().unwrap().unwrap();
        assert_eq!(f.header.stem(), "s_1_1");
        assert_eq!(f.truth.unwrap().objects.len(), 2);
    }

    #[test]
    fn real_desk_1() {
        let Some(root) = depthflow_contract::data_or_skip("washington-scenes/desk") else {
            return;
        };
        let boxes = read_scene_boxes(&root.join("desk_1.mat")).unwrap();
        assert_eq!(boxes.len(), 98);
        let names: BTreeSet<String> = boxes.iter().flatten().map(|b| b.instance_name()).collect();
        println!(
            "desk_1.mat: {} entries, {} boxes, objects {names:?}",
            boxes.len(),
            boxes.iter().map(Vec::len).sum::<usize>()
        );
        assert_eq!(
            names,
            ["cap_4", "coffee_mug_5", "soda_can_6"]
                .iter()
                .map(|s| s.to_string())
                .collect()
        );
        let empty: Vec<usize> = (1..=boxes.len())
            .filter(|&k| boxes[k - 1].is_empty())
            .collect();
        println!("desk_1.mat: frames without boxes {empty:?}");
        let mut s = open_spec(
            &format!("washington-scenes:{}", root.display()),
            &SourceOptions::default(),
        )
        .unwrap();
        assert_eq!(s.len_hint(), Some(49));
        let mut n = 0;
        let mut with_boxes = 0;
        while let Some(f) = s.next_frame() {
            let f = f.unwrap();
            let k = f.meta.frame.unwrap() as usize;
            let t = f.truth.as_ref().unwrap();
            assert_eq!(t.objects.len(), boxes[k - 1].len(), "frame {k}");
            with_boxes += !t.objects.is_empty() as usize;
            for o in &t.objects {
                assert!(
                    o.bbox.area() > 100 && o.bbox.x1 <= 640 && o.bbox.y1 <= 480,
                    "{o:?}"
                );
            }
            assert_eq!(f.header.depth_unit_m, 0.001);
            n += 1;
        }
        println!("desk_1: {n} depth frames, {with_boxes} with boxes");
        assert_eq!(n, 49);
        // only frame 1 of the odd frames has an empty entry in the file
        assert_eq!(with_boxes, 48);
    }

    #[test]
    fn real_v2() {
        let Some(root) = depthflow_contract::data_or_skip("washington-scenes-v2") else {
            return;
        };
        let mut s = open_spec(
            &format!("washington-scenes:{}", root.display()),
            &SourceOptions::default(),
        )
        .unwrap();
        let f = s.next_frame().unwrap().unwrap();
        assert_eq!(f.header.stem(), "00620");
        let mut v: Vec<u16> = f.depth.iter().copied().filter(|&d| d > 0).collect();
        v.sort_unstable();
        let median = v[v.len() / 2] as f64 * f.header.depth_unit_m;
        println!("scenes v2 00620: median {median:.3} m");
        assert!((0.5..5.0).contains(&median));
        assert!(s.next_frame().is_none());
    }
}
