//! Helpers shared by the integration tests: PNG loading and mask IoU.
#![allow(dead_code)]

use depthflow_contract::{FrameHeader, Intrinsics, SEGMENT_OBJECT, SegmentRecord};
use std::path::{Path, PathBuf};

pub fn read_u16(path: &Path) -> (u32, u32, Vec<u16>) {
    let img = image::open(path).unwrap().into_luma16();
    let (w, h) = img.dimensions();
    (w, h, img.into_raw())
}

pub fn read_mask(path: &Path) -> Vec<bool> {
    let img = image::open(path).unwrap().into_luma8();
    img.into_raw().into_iter().map(|v| v > 0).collect()
}

pub fn header(w: u32, h: u32, k: Intrinsics, unit: f64) -> FrameHeader {
    let mut f = FrameHeader {
        width: w,
        height: h,
        depth_unit_m: unit,
        ..Default::default()
    };
    f.set_intrinsics(k);
    f
}

/// The Washington camera with 0-based principal point (the brief's cx 319, cy 239).
pub fn washington() -> Intrinsics {
    Intrinsics::WASHINGTON
}

/// The 11 full frames: (depth, mask) paths.
pub fn washington_frames(dir: &Path) -> Vec<(PathBuf, PathBuf)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else if let Some(stem) = p
                .file_name()
                .and_then(|n| n.to_str())
                .and_then(|n| n.strip_suffix("_depth.png"))
            {
                out.push((p.clone(), p.with_file_name(format!("{stem}_mask.png"))));
            }
        }
    }
    out.sort();
    out
}

pub fn iou(labels: &[u16], label: u16, mask: &[bool]) -> f64 {
    let (mut inter, mut uni) = (0u64, 0u64);
    for (&l, &m) in labels.iter().zip(mask) {
        let a = l == label;
        inter += (a && m) as u64;
        uni += (a || m) as u64;
    }
    if uni == 0 {
        0.0
    } else {
        inter as f64 / uni as f64
    }
}

/// Best IoU of any object segment against `mask`.
pub fn best_object_iou(labels: &[u16], segs: &[SegmentRecord], mask: &[bool]) -> f64 {
    segs.iter()
        .enumerate()
        .filter(|(_, s)| s.kind == SEGMENT_OBJECT)
        .map(|(i, _)| iou(labels, i as u16 + 1, mask))
        .fold(0.0, f64::max)
}
