//! `tum:DIR|FILE`: TUM RGB-D. A sequence folder with `depth.txt` (`timestamp filename` lines),
//! or a plain folder of 16-bit depth PNGs (colour PNGs beside them are recognised by their
//! PNG header and skipped), or one depth PNG. 5000 counts per metre.

use crate::util::{
    FrameParts, ListSource, check_options, depth_stem, has_ext, list_files, note_left_out,
    spec_err, unit_override,
};
use crate::{FrameMeta, Source, SourceError, SourceOptions, SourceSpec, depth_io};
use depthflow_contract::Intrinsics;
use std::path::{Path, PathBuf};

/// Metres per count of TUM depth PNGs (5000 counts per metre).
pub const TUM_DEPTH_UNIT_M: f64 = 1.0 / 5000.0;

struct Entry {
    path: PathBuf,
    timestamp_ns: Option<u64>,
    index: usize,
}

pub fn open(spec: &SourceSpec, opts: &SourceOptions) -> Result<Box<dyn Source>, SourceError> {
    check_options(spec, &[])?;
    let unit = unit_override(spec, opts)?.unwrap_or(TUM_DEPTH_UNIT_M);
    let root = Path::new(&spec.path);
    let entries = if root.is_file() {
        vec![Entry {
            path: root.to_path_buf(),
            timestamp_ns: None,
            index: 0,
        }]
    } else if root.join("depth.txt").is_file() {
        read_depth_txt(&root.join("depth.txt"), root)?
    } else if root.is_dir() {
        plain_folder(spec, root)?
    } else {
        return Err(spec_err(spec, "no such file or directory"));
    };
    if entries.is_empty() {
        return Err(spec_err(spec, "no 16-bit depth PNGs found"));
    }
    Ok(Box::new(ListSource::new(entries, move |e: &Entry| {
        let (width, height, depth) = depth_io::load_depth_png(&e.path)?;
        let stem = depth_stem(&e.path);
        let frame = stem.parse::<u32>().ok().or(u32::try_from(e.index).ok());
        Ok(FrameParts {
            stem,
            width,
            height,
            intrinsics: Intrinsics::TUM_DEFAULT,
            depth_unit_m: unit,
            depth,
            meta: FrameMeta {
                frame,
                path: Some(e.path.clone()),
                timestamp_ns: e.timestamp_ns,
                ..FrameMeta::default()
            },
            truth: None,
        }
        .into_frame())
    })))
}

fn plain_folder(spec: &SourceSpec, root: &Path) -> Result<Vec<Entry>, SourceError> {
    let all = list_files(root)?;
    let n = all.len();
    let png: Vec<PathBuf> = all.into_iter().filter(|p| has_ext(p, "png")).collect();
    let others = n - png.len();
    // A PNG whose header cannot be read is kept: decoding it then reports the error for that
    // frame instead of the file silently vanishing.
    let (png, not_depth) = depth_io::depth_pngs(png);
    note_left_out(spec, not_depth, others);
    Ok(png
        .into_iter()
        .enumerate()
        .map(|(index, path)| Entry {
            path,
            timestamp_ns: None,
            index,
        })
        .collect())
}

fn read_depth_txt(list: &Path, root: &Path) -> Result<Vec<Entry>, SourceError> {
    let text = std::fs::read_to_string(list).map_err(|source| SourceError::Io {
        path: list.to_path_buf(),
        source,
    })?;
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let bad = |reason: String| SourceError::File {
            path: list.to_path_buf(),
            reason: format!("line {}: {reason}", n + 1),
        };
        let mut it = line.split_whitespace();
        let (Some(ts), Some(file)) = (it.next(), it.next()) else {
            return Err(bad("expected `timestamp filename`".into()));
        };
        let ns = seconds_to_ns(ts).ok_or_else(|| bad(format!("bad timestamp `{ts}`")))?;
        out.push(Entry {
            path: root.join(file),
            timestamp_ns: Some(ns),
            index: out.len(),
        });
    }
    Ok(out)
}

/// `1305031102.160407` seconds to ns, exactly (no float rounding).
pub fn seconds_to_ns(s: &str) -> Option<u64> {
    let (int, frac) = s.split_once('.').unwrap_or((s, ""));
    if int.is_empty() && frac.is_empty() {
        return None;
    }
    if !int.bytes().all(|c| c.is_ascii_digit()) || !frac.bytes().all(|c| c.is_ascii_digit()) {
        return None;
    }
    let secs: u64 = if int.is_empty() { 0 } else { int.parse().ok()? };
    let mut frac9 = frac.chars().take(9).collect::<String>();
    while frac9.len() < 9 {
        frac9.push('0');
    }
    let nanos: u64 = frac9.parse().ok()?;
    secs.checked_mul(1_000_000_000)?.checked_add(nanos)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::open as open_spec;

    #[test]
    fn timestamps() {
        assert_eq!(
            seconds_to_ns("1305031102.160407"),
            Some(1_305_031_102_160_407_000)
        );
        assert_eq!(seconds_to_ns("5"), Some(5_000_000_000));
        assert_eq!(seconds_to_ns("0.0000000019"), Some(1));
        assert_eq!(seconds_to_ns("-1.0"), None);
        assert_eq!(seconds_to_ns("."), None);
        assert_eq!(seconds_to_ns("99999999999999999999"), None);
    }

    #[test]
    fn generated_depth_txt_and_plain_folder() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        std::fs::create_dir(d.join("depth")).unwrap();
        depth_io::write_depth_png(&d.join("depth/10.5.png"), 2, 2, &[5000, 0, 10000, 1]).unwrap();
        depth_io::write_depth_png(&d.join("depth/11.png"), 2, 2, &[1, 2, 3, 4]).unwrap();
        std::fs::write(
            d.join("depth.txt"),
            "# depth maps\n# timestamp filename\n10.5 depth/10.5.png\n11.000001 depth/11.png\n12 depth/missing.png\n",
        )
        .unwrap();
        let mut s = open_spec(&format!("tum:{}", d.display()), &SourceOptions::default()).unwrap();
        assert_eq!(s.len_hint(), Some(3));
        let f = s.next_frame().unwrap().unwrap();
        assert_eq!(f.header.stem(), "10_5");
        assert_eq!(f.meta.timestamp_ns, Some(10_500_000_000));
        assert_eq!(f.header.capture_wall_ns, 10_500_000_000);
        assert_eq!(f.header.depth_unit_m, 0.0002);
        assert_eq!(f.header.fx, Intrinsics::TUM_DEFAULT.fx);
        assert_eq!(f.depth, vec![5000, 0, 10000, 1]);
        let f = s.next_frame().unwrap().unwrap();
        assert_eq!(f.meta.timestamp_ns, Some(11_000_001_000));
        let e = s.next_frame().unwrap().unwrap_err().to_string();
        assert!(e.contains("missing.png"), "{e}");
        assert!(s.next_frame().is_none());
        assert!(s.rewind());
        assert_eq!(s.next_frame().unwrap().unwrap().header.stem(), "10_5");

        // plain folder: colour PNGs skipped, natural order
        let p = dir.path().join("plain");
        std::fs::create_dir(&p).unwrap();
        for n in [10, 2, 1] {
            depth_io::write_depth_png(&p.join(format!("{n}_depth.png")), 1, 1, &[n]).unwrap();
            image::RgbImage::new(1, 1)
                .save(p.join(format!("{n}.png")))
                .unwrap();
        }
        let mut s = open_spec(&format!("tum:{}", p.display()), &SourceOptions::default()).unwrap();
        let stems: Vec<_> = std::iter::from_fn(|| s.next_frame())
            .map(|f| f.unwrap().header.stem())
            .collect();
        assert_eq!(stems, ["1", "2", "10"]);
        assert!(open_spec("tum:/nonexistent/x", &SourceOptions::default()).is_err());
        assert!(
            open_spec(
                &format!("tum:{}?bogus=1", p.display()),
                &SourceOptions::default()
            )
            .is_err()
        );
    }

    #[test]
    fn real_tum_frames() {
        for sub in [
            "tum-fr1-desk",
            "open3d-testdata/other_formats/TUM_depth.png",
        ] {
            let Some(path) = depthflow_contract::data_or_skip(sub) else {
                continue;
            };
            let mut s = open_spec(
                &format!("tum:{}", path.display()),
                &SourceOptions::default(),
            )
            .unwrap();
            let mut n = 0;
            while let Some(f) = s.next_frame() {
                let f = f.unwrap();
                assert_eq!((f.header.width, f.header.height), (640, 480));
                assert_eq!(f.header.depth_unit_m, 0.0002);
                let mut valid: Vec<u16> = f.depth.iter().copied().filter(|&v| v > 0).collect();
                valid.sort_unstable();
                let median_m = valid[valid.len() / 2] as f64 * f.header.depth_unit_m;
                println!(
                    "{sub} {}: median depth {median_m:.3} m, valid {:.1}%",
                    f.header.stem(),
                    100.0 * valid.len() as f64 / f.depth.len() as f64
                );
                assert!((0.5..4.0).contains(&median_m), "median {median_m}");
                n += 1;
            }
            if sub == "tum-fr1-desk" {
                assert_eq!(n, 2);
            } else {
                assert_eq!(n, 1);
            }
        }
    }
}
