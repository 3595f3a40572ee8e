//! `nyu-raw:FILE|DIR`: NYU Depth raw Kinect dumps (`*.pgm`).
//!
//! The header says P5 with maxval 65535 (so big-endian by the PGM spec), but the samples are
//! little-endian 11-bit disparities; 2047 means no reading. They are converted to millimetres
//! with NYU's own formula, `metres = 351.3 / (1092.5 - raw)`.

use crate::util::{
    FrameParts, ListSource, check_options, depth_stem, has_ext, list_files, spec_err,
};
use crate::{FrameMeta, Source, SourceError, SourceOptions, SourceSpec, depth_io};
use depthflow_contract::Intrinsics;
use std::path::{Path, PathBuf};

/// Disparity value of "no reading".
pub const NYU_INVALID: u16 = 2047;
/// Depths beyond this are noise in the raw Kinect data and become 0.
pub const NYU_MAX_M: f64 = 10.0;

/// One raw disparity to millimetres (0 = invalid or out of range).
pub fn disparity_to_mm(raw: u16) -> u16 {
    if raw >= NYU_INVALID {
        return 0;
    }
    let m = 351.3 / (1092.5 - raw as f64);
    if !(m > 0.0 && m <= NYU_MAX_M) {
        return 0;
    }
    (m * 1000.0).round() as u16
}

pub fn open(spec: &SourceSpec, opts: &SourceOptions) -> Result<Box<dyn Source>, SourceError> {
    check_options(spec, &[])?;
    if opts.depth_scale.is_some() {
        // the output is always millimetres; a scale would only mislabel it
        tracing::warn!("nyu-raw: --depth-scale ignored (output is millimetres)");
    }
    let root = Path::new(&spec.path);
    let files: Vec<PathBuf> = if root.is_file() {
        vec![root.to_path_buf()]
    } else if root.is_dir() {
        list_files(root)?
            .into_iter()
            .filter(|p| has_ext(p, "pgm"))
            .collect()
    } else {
        return Err(spec_err(spec, "no such file or directory"));
    };
    if files.is_empty() {
        return Err(spec_err(spec, "no .pgm files found"));
    }
    Ok(Box::new(ListSource::new(
        files.into_iter().enumerate().collect(),
        |(i, path): &(usize, PathBuf)| load(path, *i),
    )))
}

/// A NYU raw dump's bytes as `(width, height, millimetres)`.
pub fn decode_raw(bytes: &[u8]) -> Result<(u32, u32, Vec<u16>), String> {
    let pgm = depth_io::parse_pgm(bytes)?;
    if pgm.maxval <= 255 {
        return Err(format!(
            "8-bit PGM (maxval {}), not NYU raw disparity",
            pgm.maxval
        ));
    }
    let depth = pgm
        .raw
        .chunks_exact(2)
        .map(|c| disparity_to_mm(u16::from_le_bytes([c[0], c[1]])))
        .collect();
    Ok((pgm.width, pgm.height, depth))
}

fn load(path: &Path, index: usize) -> Result<crate::Frame, SourceError> {
    let bytes = depth_io::read_bytes(path)?;
    let (width, height, depth) = decode_raw(&bytes).map_err(|reason| SourceError::File {
        path: path.to_path_buf(),
        reason,
    })?;
    let stem = depth_stem(path);
    Ok(FrameParts {
        stem: stem.clone(),
        width,
        height,
        intrinsics: Intrinsics::NYU,
        depth_unit_m: 0.001,
        depth,
        meta: FrameMeta {
            frame: stem.parse().ok().or(u32::try_from(index).ok()),
            path: Some(path.to_path_buf()),
            ..FrameMeta::default()
        },
        truth: None,
    }
    .into_frame())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::open as open_spec;

    #[test]
    fn formula_on_known_values() {
        assert_eq!(disparity_to_mm(2047), 0);
        assert_eq!(disparity_to_mm(3000), 0);
        // 351.3 / (1092.5 - 600) = 0.713299... m
        assert_eq!(disparity_to_mm(600), 713);
        // 351.3 / 92.5 = 3.797838 m
        assert_eq!(disparity_to_mm(1000), 3798);
        // 351.3 / 1092.5 = 0.321556 m
        assert_eq!(disparity_to_mm(0), 322);
        // 351.3 / 35.5 = 9.896 m (kept), 351.3 / 34.5 = 10.18 m (beyond 10 m: dropped)
        assert_eq!(disparity_to_mm(1057), 9896);
        assert_eq!(disparity_to_mm(1058), 0);
        // beyond the pole: negative depth
        assert_eq!(disparity_to_mm(1093), 0);
    }

    #[test]
    fn generated_file_is_read_little_endian() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("raw.pgm");
        let mut b = b"P5\n3 1\n65535\n".to_vec();
        for v in [600u16, 2047, 1000] {
            b.extend_from_slice(&v.to_le_bytes());
        }
        std::fs::write(&p, &b).unwrap();
        std::fs::write(dir.path().join("short.pgm"), &b[..b.len() - 1]).unwrap();
        let mut s = open_spec(
            &format!("nyu-raw:{}", dir.path().display()),
            &SourceOptions::default(),
        )
        .unwrap();
        let f = s.next_frame().unwrap().unwrap();
        assert_eq!(f.depth, vec![713, 0, 3798]);
        assert_eq!(f.header.stem(), "raw");
        let e = s.next_frame().unwrap().unwrap_err().to_string();
        assert!(e.contains("short.pgm") && e.contains("truncated"), "{e}");
        assert!(s.next_frame().is_none());
    }

    #[test]
    fn real_nyu_raw() {
        let Some(p) =
            depthflow_contract::data_or_skip("open3d-testdata/other_formats/NYU_depth.pgm")
        else {
            return;
        };
        let mut s = open_spec(
            &format!("nyu-raw:{}", p.display()),
            &SourceOptions::default(),
        )
        .unwrap();
        let f = s.next_frame().unwrap().unwrap();
        assert_eq!((f.header.width, f.header.height), (640, 480));
        let mut v: Vec<u16> = f.depth.iter().copied().filter(|&d| d > 0).collect();
        v.sort_unstable();
        let valid = v.len() as f64 / f.depth.len() as f64;
        let median = v[v.len() / 2];
        println!(
            "NYU raw: valid {:.1}%, median {median} mm, range {}..{}",
            valid * 100.0,
            v[0],
            v[v.len() - 1]
        );
        assert!(valid > 0.5);
        assert!((500..6000).contains(&median));
        assert!(v[v.len() - 1] <= 10_000);
    }
}
