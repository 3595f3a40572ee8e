//! `washington-object:DIR[?classes=a,b]`: the UW RGB-D Object dataset.
//!
//! Cropped layout: `<cat>_<inst>_<video>_<frame>_depthcrop.png` with `_maskcrop.png` and
//! `_loc.txt` (`col,row`, 1-based top-left of the crop in the 640x480 frame). The crop is put
//! back at its place in a 640x480 frame (zeros elsewhere), so every frame has the camera's
//! geometry and the intrinsics hold. Full-frame layout: `<...>_depth.png` with `_mask.png`.
//! The mask becomes instance 1 of the ground truth.

use crate::util::{
    FrameParts, ListSource, check_options, class_list, file_name, spec_err, unit_override,
    walk_files,
};
use crate::{
    FrameMeta, GroundTruth, Source, SourceError, SourceOptions, SourceSpec, TruthObject, depth_io,
};
use depthflow_contract::{Intrinsics, PixelBox};
use std::path::{Path, PathBuf};

/// The Kinect frame the crops were cut from.
pub const FRAME_WIDTH: u32 = 640;
pub const FRAME_HEIGHT: u32 = 480;

#[derive(Debug, Clone, PartialEq, Eq)]
enum Layout {
    /// depth crop, mask crop, loc file
    Crop {
        mask: PathBuf,
        loc: PathBuf,
    },
    Full {
        mask: PathBuf,
    },
}

/// A depth file whose name does not parse.
#[derive(Debug, Clone)]
struct Misnamed(PathBuf);

#[derive(Debug, Clone)]
struct Entry {
    category: String,
    instance_num: u32,
    video: u32,
    frame: u32,
    depth: PathBuf,
    layout: Layout,
}

impl Entry {
    fn instance(&self) -> String {
        format!("{}_{}", self.category, self.instance_num)
    }
    fn stem(&self) -> String {
        crate::util::safe_stem(&format!(
            "{}_{}_{}",
            self.instance(),
            self.video,
            self.frame
        ))
    }
}

/// Splits `apple_1_1_12` (category may contain `_`) into (category, instance, video, frame).
pub fn parse_name(base: &str) -> Option<(String, u32, u32, u32)> {
    let mut it = base.rsplitn(4, '_');
    let frame = it.next()?.parse().ok()?;
    let video = it.next()?.parse().ok()?;
    let inst = it.next()?.parse().ok()?;
    let cat = it.next()?;
    if cat.is_empty() {
        return None;
    }
    Some((cat.to_string(), inst, video, frame))
}

/// A depth file of the dataset's layouts (None: some other file); a depth file whose name
/// does not parse is an error, so that it is reported and counted, not left out silently.
fn entry_for(path: &Path) -> Option<Result<Entry, Misnamed>> {
    let name = file_name(path);
    let dir = path.parent().unwrap_or(Path::new(""));
    let (base, layout) = if let Some(b) = name.strip_suffix("_depthcrop.png") {
        (
            b,
            Layout::Crop {
                mask: dir.join(format!("{b}_maskcrop.png")),
                loc: dir.join(format!("{b}_loc.txt")),
            },
        )
    } else if let Some(b) = name.strip_suffix("_depth.png") {
        (
            b,
            Layout::Full {
                mask: dir.join(format!("{b}_mask.png")),
            },
        )
    } else {
        return None;
    };
    let Some((category, instance_num, video, frame)) = parse_name(base) else {
        return Some(Err(Misnamed(path.to_path_buf())));
    };
    Some(Ok(Entry {
        category,
        instance_num,
        video,
        frame,
        depth: path.to_path_buf(),
        layout,
    }))
}

pub fn open(spec: &SourceSpec, opts: &SourceOptions) -> Result<Box<dyn Source>, SourceError> {
    check_options(spec, &["classes"])?;
    let unit = unit_override(spec, opts)?.unwrap_or(0.001);
    let root = Path::new(&spec.path);
    if !root.is_dir() {
        return Err(spec_err(spec, "not a directory"));
    }
    let classes = class_list(spec);
    let mut entries = Vec::new();
    let mut misnamed = Vec::new();
    for found in walk_files(root)?.iter().filter_map(|p| entry_for(p)) {
        match found {
            Ok(e) if classes.is_empty() || classes.contains(&e.category) => entries.push(e),
            Ok(_) => {}
            Err(m) => misnamed.push(m),
        }
    }
    // The dataset's own order, independent of directory layout; path breaks ties (the same
    // frame in both layouts).
    entries.sort_by(|a, b| {
        (&a.category, a.instance_num, a.video, a.frame, &a.depth).cmp(&(
            &b.category,
            b.instance_num,
            b.video,
            b.frame,
            &b.depth,
        ))
    });
    if entries.is_empty() {
        return Err(spec_err(
            spec,
            if classes.is_empty() {
                "no *_depthcrop.png or *_depth.png frames found".to_string()
            } else {
                format!("no frames of classes {}", classes.join(","))
            },
        ));
    }
    // Misnamed depth files come last, each reported (and counted by the reader) as it is
    // reached: their class is unknown, so a `classes` filter cannot tell them apart.
    let items: Vec<Result<Entry, Misnamed>> = entries
        .into_iter()
        .map(Ok)
        .chain(misnamed.into_iter().map(Err))
        .collect();
    Ok(Box::new(ListSource::new(items, move |e| match e {
        Ok(e) => load(e, unit),
        Err(Misnamed(path)) => Err(file_err(
            path,
            "depth file name is not <category>_<instance>_<video>_<frame>",
        )),
    })))
}

fn file_err(path: &Path, reason: impl Into<String>) -> SourceError {
    SourceError::File {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// Reads `col,row` (1-based) as the 0-based top-left corner.
pub fn read_loc(path: &Path) -> Result<(u32, u32), SourceError> {
    let text = std::fs::read_to_string(path).map_err(|source| SourceError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let bad = || {
        file_err(
            path,
            format!("expected `col,row` (1-based), found `{}`", text.trim()),
        )
    };
    let (c, r) = text.trim().split_once(',').ok_or_else(bad)?;
    let c: u32 = c.trim().parse().map_err(|_| bad())?;
    let r: u32 = r.trim().parse().map_err(|_| bad())?;
    if c == 0 || r == 0 {
        return Err(bad());
    }
    Ok((c - 1, r - 1))
}

/// Bounding box of the set pixels of a `width`-wide mask, or `None` when none is set.
pub fn mask_bbox(mask: &[bool], width: u32) -> Option<PixelBox> {
    let w = width as usize;
    if w == 0 {
        return None;
    }
    let mut b: Option<PixelBox> = None;
    for (i, _) in mask.iter().enumerate().filter(|(_, m)| **m) {
        let (x, y) = ((i % w) as u32, (i / w) as u32);
        let bb = b.get_or_insert(PixelBox {
            x0: x,
            y0: y,
            x1: x + 1,
            y1: y + 1,
        });
        bb.x0 = bb.x0.min(x);
        bb.x1 = bb.x1.max(x + 1);
        bb.y1 = bb.y1.max(y + 1);
    }
    b
}

fn load(e: &Entry, unit: f64) -> Result<crate::Frame, SourceError> {
    let (w, h, depth, instance) = match &e.layout {
        Layout::Full { mask } => {
            let (w, h, depth) = depth_io::load_depth_png(&e.depth)?;
            let (mw, mh, m) = depth_io::load_mask_png(mask)?;
            if (mw, mh) != (w, h) {
                return Err(file_err(
                    mask,
                    format!("mask is {mw}x{mh}, depth {} is {w}x{h}", e.depth.display()),
                ));
            }
            (w, h, depth, m)
        }
        Layout::Crop { mask, loc } => {
            let (cw, ch, crop) = depth_io::load_depth_png(&e.depth)?;
            let (x0, y0) = read_loc(loc)?;
            let (mw, mh, m) = depth_io::load_mask_png(mask)?;
            if (mw, mh) != (cw, ch) {
                return Err(file_err(
                    mask,
                    format!(
                        "mask is {mw}x{mh}, depth crop {} is {cw}x{ch}",
                        e.depth.display()
                    ),
                ));
            }
            if x0 as u64 + cw as u64 > FRAME_WIDTH as u64
                || y0 as u64 + ch as u64 > FRAME_HEIGHT as u64
            {
                return Err(file_err(
                    loc,
                    format!(
                        "crop {cw}x{ch} at col {}, row {} (1-based) falls outside the {FRAME_WIDTH}x{FRAME_HEIGHT} frame",
                        x0 + 1,
                        y0 + 1
                    ),
                ));
            }
            let n = (FRAME_WIDTH * FRAME_HEIGHT) as usize;
            let mut depth = vec![0u16; n];
            let mut inst = vec![false; n];
            let fw = FRAME_WIDTH as usize;
            for row in 0..ch as usize {
                let src = row * cw as usize..(row + 1) * cw as usize;
                let dst_start = (y0 as usize + row) * fw + x0 as usize;
                let dst = dst_start..dst_start + cw as usize;
                // bounds were checked above; get() keeps a logic slip from panicking
                if let (Some(d), Some(s), Some(di), Some(si)) = (
                    depth.get_mut(dst.clone()),
                    crop.get(src.clone()),
                    inst.get_mut(dst),
                    m.get(src),
                ) {
                    d.copy_from_slice(s);
                    di.copy_from_slice(si);
                }
            }
            (FRAME_WIDTH, FRAME_HEIGHT, depth, inst)
        }
    };
    let instance_img: Vec<u16> = instance.iter().map(|&b| b as u16).collect();
    let objects = mask_bbox(&instance, w)
        .map(|bbox| TruthObject {
            instance: 1,
            class_name: e.category.clone(),
            instance_name: Some(e.instance()),
            bbox,
            center: None,
            size: None,
            yaw: None,
        })
        .into_iter()
        .collect();
    Ok(FrameParts {
        stem: e.stem(),
        width: w,
        height: h,
        intrinsics: Intrinsics::WASHINGTON,
        depth_unit_m: unit,
        depth,
        meta: FrameMeta {
            category: Some(e.category.clone()),
            instance: Some(e.instance()),
            video: Some(e.video),
            frame: Some(e.frame),
            path: Some(e.depth.clone()),
            timestamp_ns: None,
            cropped: matches!(e.layout, Layout::Crop { .. }),
            capture_age_ns: None,
        },
        truth: Some(GroundTruth {
            instance: Some(instance_img),
            objects,
            planes: Vec::new(),
        }),
    }
    .into_frame())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Frame, open as open_spec};
    use std::collections::BTreeMap;

    fn write_mask(path: &Path, w: u32, h: u32, set: impl Fn(u32, u32) -> bool) {
        let img =
            image::GrayImage::from_fn(w, h, |x, y| image::Luma([if set(x, y) { 255 } else { 0 }]));
        img.save(path).unwrap();
    }

    fn write_crop(dir: &Path, base: &str, w: u32, h: u32, loc: &str) {
        let depth: Vec<u16> = (0..w * h).map(|i| 500 + i as u16).collect();
        depth_io::write_depth_png(&dir.join(format!("{base}_depthcrop.png")), w, h, &depth)
            .unwrap();
        write_mask(&dir.join(format!("{base}_maskcrop.png")), w, h, |x, y| {
            x >= 1 && y >= 1 && x < w - 1 && y < h - 1
        });
        std::fs::write(dir.join(format!("{base}_loc.txt")), loc).unwrap();
    }

    fn all(s: &mut Box<dyn Source>) -> Vec<Result<Frame, SourceError>> {
        std::iter::from_fn(|| s.next_frame()).collect()
    }

    #[test]
    fn names() {
        assert_eq!(parse_name("apple_1_1_12"), Some(("apple".into(), 1, 1, 12)));
        assert_eq!(
            parse_name("cereal_box_2_4_100"),
            Some(("cereal_box".into(), 2, 4, 100))
        );
        assert_eq!(parse_name("_1_1_1"), None);
        assert_eq!(parse_name("apple_x_1_1"), None);
        assert_eq!(parse_name("1_1_1"), None);
    }

    #[test]
    fn generated_crops_placed_back_with_errors_in_between() {
        let dir = tempfile::tempdir().unwrap();
        let a = dir.path().join("apple/apple_1");
        let b = dir.path().join("soda_can/soda_can_2");
        std::fs::create_dir_all(&a).unwrap();
        std::fs::create_dir_all(&b).unwrap();
        write_crop(&a, "apple_1_1_10", 5, 4, "11,21\n");
        write_crop(&a, "apple_1_1_2", 5, 4, "1,1");
        write_crop(&a, "apple_1_1_3", 5, 4, "bad");
        write_crop(&a, "apple_1_1_4", 5, 4, "637,1"); // 636 + 5 > 640
        write_crop(&a, "apple_1_1_5", 5, 4, "1,1");
        std::fs::remove_file(a.join("apple_1_1_5_maskcrop.png")).unwrap();
        write_crop(&a, "apple_1_1_6", 5, 4, "1,1");
        // truncated depth PNG
        let p = a.join("apple_1_1_6_depthcrop.png");
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
        write_crop(&b, "soda_can_2_1_1", 3, 3, "636,478");

        let spec = format!("washington-object:{}", dir.path().display());
        let mut s = open_spec(&spec, &SourceOptions::default()).unwrap();
        assert_eq!(s.len_hint(), Some(7));
        let got = all(&mut s);
        let f = got[0].as_ref().unwrap();
        assert_eq!(f.header.stem(), "apple_1_1_2");
        assert_eq!((f.header.width, f.header.height), (640, 480));
        assert_eq!(f.depth[0], 500);
        assert_eq!(f.depth[640 + 1], 506);
        assert_eq!(f.depth[5], 0);
        let t = f.truth.as_ref().unwrap();
        assert_eq!(t.objects.len(), 1);
        assert_eq!(
            t.objects[0].bbox,
            PixelBox {
                x0: 1,
                y0: 1,
                x1: 4,
                y1: 3
            }
        );
        assert_eq!(t.objects[0].class_name, "apple");
        assert_eq!(t.objects[0].instance_name.as_deref(), Some("apple_1"));
        let inst = t.instance.as_ref().unwrap();
        assert_eq!(inst.iter().filter(|&&v| v == 1).count(), 6);
        assert_eq!(f.meta.video, Some(1));
        assert_eq!(f.meta.frame, Some(2));
        assert!(f.meta.cropped);

        let e = got[1].as_ref().unwrap_err().to_string();
        assert!(e.contains("apple_1_1_3_loc.txt"), "{e}");
        let e = got[2].as_ref().unwrap_err().to_string();
        assert!(
            e.contains("apple_1_1_4_loc.txt") && e.contains("outside"),
            "{e}"
        );
        let e = got[3].as_ref().unwrap_err().to_string();
        assert!(e.contains("apple_1_1_5_maskcrop.png"), "{e}");
        let e = got[4].as_ref().unwrap_err().to_string();
        assert!(e.contains("apple_1_1_6_depthcrop.png"), "{e}");
        // after the errors, frames still come, in numeric frame order
        let f = got[5].as_ref().unwrap();
        assert_eq!(f.header.stem(), "apple_1_1_10");
        assert_eq!(
            f.truth.as_ref().unwrap().objects[0].bbox,
            PixelBox {
                x0: 11,
                y0: 21,
                x1: 14,
                y1: 23
            }
        );
        let f = got[6].as_ref().unwrap();
        assert_eq!(f.meta.category.as_deref(), Some("soda_can"));
        assert_eq!(f.depth[479 * 640 + 637], 508);
        assert_eq!(f.depth[479 * 640 + 639], 0);

        let mut s = open_spec(
            &format!("{spec}?classes=soda_can"),
            &SourceOptions::default(),
        )
        .unwrap();
        assert_eq!(s.len_hint(), Some(1));
        assert!(s.next_frame().unwrap().is_ok());
        assert!(open_spec(&format!("{spec}?classes=pear"), &SourceOptions::default()).is_err());
    }

    #[test]
    fn real_cropped_dataset() {
        let Some(root) = depthflow_contract::data_or_skip("washington-object") else {
            return;
        };
        let mut s = open_spec(
            &format!("washington-object:{}", root.display()),
            &SourceOptions::default(),
        )
        .unwrap();
        let total = s.len_hint().unwrap();
        let mut per: BTreeMap<String, usize> = BTreeMap::new();
        let mut prev: Option<(String, u32, u32)> = None;
        let mut errors = 0;
        let mut exact = 0;
        let mut stems = std::collections::BTreeSet::new();
        while let Some(f) = s.next_frame() {
            let f = match f {
                Ok(f) => f,
                Err(e) => {
                    // a frame with a missing file still counts for its instance
                    println!("error: {e}");
                    let (SourceError::Io { path, .. } | SourceError::File { path, .. }) = &e else {
                        panic!("error without a path: {e}");
                    };
                    let name = file_name(path);
                    let base = name.rsplit_once('_').unwrap().0;
                    let (cat, inst, _, _) = parse_name(base).unwrap();
                    *per.entry(format!("{cat}_{inst}")).or_default() += 1;
                    errors += 1;
                    continue;
                }
            };
            let inst = f.meta.instance.clone().unwrap();
            *per.entry(inst.clone()).or_default() += 1;
            let key = (inst, f.meta.video.unwrap(), f.meta.frame.unwrap());
            if let Some(p) = &prev
                && p.0 == key.0
            {
                assert!((p.1, p.2) < (key.1, key.2), "order {p:?} then {key:?}");
            }
            prev = Some(key);
            assert!(stems.insert(f.header.stem()));
            // the mask's box lies inside the placed crop: loc + crop size
            let path = f.meta.path.clone().unwrap();
            let base = path.to_string_lossy().replace("_depthcrop.png", "");
            let (x0, y0) = read_loc(Path::new(&format!("{base}_loc.txt"))).unwrap();
            let info = depth_io::probe_png(&path).unwrap();
            let crop = PixelBox {
                x0,
                y0,
                x1: x0 + info.width,
                y1: y0 + info.height,
            };
            let t = f.truth.as_ref().unwrap();
            for o in &t.objects {
                exact += (o.bbox == crop) as usize;
                if stems.len() <= 2 {
                    println!(
                        "{}: mask box {:?}, crop {:?}",
                        f.header.stem(),
                        o.bbox,
                        crop
                    );
                }
                assert!(
                    o.bbox.x0 >= crop.x0
                        && o.bbox.y0 >= crop.y0
                        && o.bbox.x1 <= crop.x1
                        && o.bbox.y1 <= crop.y1,
                    "{}: {:?} not inside {:?}",
                    f.header.stem(),
                    o.bbox,
                    crop
                );
            }
            // no depth outside the crop
            let outside = f
                .depth
                .iter()
                .enumerate()
                .filter(|(i, v)| {
                    let (x, y) = ((i % 640) as u32, (i / 640) as u32);
                    **v != 0 && !(x >= crop.x0 && x < crop.x1 && y >= crop.y0 && y < crop.y1)
                })
                .count();
            assert_eq!(outside, 0);
        }
        println!(
            "washington-object: {total} frames, {errors} errors, mask box == crop box in {exact}, per instance {per:?}"
        );
        // the copy in shared/data lacks one mask (apple_1_1_22_maskcrop.png)
        assert!(errors <= 1);
        assert_eq!(per["apple_1"], 408);
        assert_eq!(per["ball_1"], 820);
        assert_eq!(per["bowl_1"], 580);
        assert_eq!(per["banana_1"], 100);
        assert_eq!(per["cell_phone_1"], 3);
        for two in [
            "bowl_2",
            "cap_1",
            "cap_2",
            "cereal_box_1",
            "cereal_box_2",
            "coffee_mug_1",
            "coffee_mug_2",
            "soda_can_1",
            "soda_can_2",
        ] {
            assert_eq!(per[two], 2, "{two}");
        }
        assert_eq!(total, per.values().sum::<usize>());

        let s = open_spec(
            &format!("washington-object:{}?classes=banana,cap", root.display()),
            &SourceOptions::default(),
        )
        .unwrap();
        assert_eq!(s.len_hint(), Some(104));
    }

    #[test]
    fn real_full_frames() {
        let Some(root) = depthflow_contract::data_or_skip("washington-object-full") else {
            return;
        };
        let mut s = open_spec(
            &format!("washington-object:{}", root.display()),
            &SourceOptions::default(),
        )
        .unwrap();
        assert_eq!(s.len_hint(), Some(11));
        while let Some(f) = s.next_frame() {
            let f = f.unwrap();
            assert!(!f.meta.cropped);
            let t = f.truth.as_ref().unwrap();
            let o = &t.objects[0];
            let px = t
                .instance
                .as_ref()
                .unwrap()
                .iter()
                .filter(|&&v| v == 1)
                .count();
            println!("{} {:?} mask px {px}", f.header.stem(), o.bbox);
            assert!(px > 100);
            // the full-frame mask's box matches the crop location the dataset gives
            let path = f.meta.path.clone().unwrap();
            let base = path.to_string_lossy().replace("_depth.png", "");
            let (x0, y0) = read_loc(Path::new(&format!("{base}_loc.txt"))).unwrap();
            assert!(
                o.bbox.x0.abs_diff(x0) <= 10 && o.bbox.y0.abs_diff(y0) <= 10,
                "{:?} vs loc {x0},{y0}",
                o.bbox
            );
        }
    }

    /// Frames that are in both copies: the crop put back at its loc must give the full
    /// frame's depth inside the crop and the full frame's mask, pixel for pixel.
    #[test]
    fn real_placed_back_crops_match_full_frames() {
        let (Some(crops), Some(full)) = (
            depthflow_contract::data_or_skip("washington-object"),
            depthflow_contract::data_or_skip("washington-object-full"),
        ) else {
            return;
        };
        let o = SourceOptions::default();
        let mut crop_frames: BTreeMap<String, Frame> = BTreeMap::new();
        let mut s = open_spec(&format!("washington-object:{}", crops.display()), &o).unwrap();
        while let Some(f) = s.next_frame() {
            if let Ok(f) = f
                && f.meta.video == Some(1)
                && f.meta.frame.is_some_and(|n| n <= 3)
            {
                crop_frames.insert(f.header.stem(), f);
            }
        }
        let mut s = open_spec(&format!("washington-object:{}", full.display()), &o).unwrap();
        let mut compared = 0;
        while let Some(f) = s.next_frame() {
            let f = f.unwrap();
            let Some(c) = crop_frames.get(&f.header.stem()) else {
                continue;
            };
            let (tf, tc) = (f.truth.as_ref().unwrap(), c.truth.as_ref().unwrap());
            assert_eq!(
                tf.objects[0].bbox,
                tc.objects[0].bbox,
                "{}",
                f.header.stem()
            );
            assert_eq!(tf.instance, tc.instance, "{}", f.header.stem());
            let mut same = 0;
            let mut inside = 0;
            for (i, (&a, &b)) in f.depth.iter().zip(&c.depth).enumerate() {
                if b != 0 || tc.instance.as_ref().unwrap()[i] == 1 {
                    inside += 1;
                    same += (a == b) as usize;
                }
            }
            println!(
                "{}: box {:?}, depth equal at {same}/{inside} crop pixels",
                f.header.stem(),
                tc.objects[0].bbox
            );
            assert_eq!(same, inside);
            compared += 1;
        }
        assert_eq!(compared, 11);
    }
}
