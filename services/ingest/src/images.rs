//! `images:DIR|FILE[?scale=M&fx=&fy=&cx=&cy=]`: plain depth images, 16-bit grey PNG or binary
//! PGM (maxval > 255 read big-endian, as the PGM spec says). In a folder, colour PNGs are
//! skipped. The unit is `--depth-scale`, else `?scale=`, else millimetres.

use crate::util::{
    FrameParts, ListSource, check_options, depth_stem, has_ext, list_files, natural_path_cmp,
    note_left_out, parse_option, spec_err, unit_override,
};
use crate::{FrameMeta, Source, SourceError, SourceOptions, SourceSpec, depth_io};
use depthflow_contract::Intrinsics;
use std::path::{Path, PathBuf};

/// Kinect v1 defaults for images that come without calibration.
pub const KINECT_DEFAULT: Intrinsics = Intrinsics {
    fx: 525.0,
    fy: 525.0,
    cx: 319.5,
    cy: 239.5,
};

pub fn open(spec: &SourceSpec, opts: &SourceOptions) -> Result<Box<dyn Source>, SourceError> {
    check_options(spec, &["scale", "fx", "fy", "cx", "cy"])?;
    let scale = match unit_override(spec, opts)? {
        Some(s) => s,
        None => parse_option::<f64>(spec, "scale")?.unwrap_or(0.001),
    };
    if !(scale.is_finite() && scale > 0.0) {
        return Err(spec_err(
            spec,
            format!("scale {scale} is not a positive number"),
        ));
    }
    let k = Intrinsics {
        fx: parse_option(spec, "fx")?.unwrap_or(KINECT_DEFAULT.fx),
        fy: parse_option(spec, "fy")?.unwrap_or(KINECT_DEFAULT.fy),
        cx: parse_option(spec, "cx")?.unwrap_or(KINECT_DEFAULT.cx),
        cy: parse_option(spec, "cy")?.unwrap_or(KINECT_DEFAULT.cy),
    };
    let usable = k.fx.is_finite() && k.fy.is_finite() && k.fx > 0.0 && k.fy > 0.0;
    if !usable || !k.cx.is_finite() || !k.cy.is_finite() {
        return Err(spec_err(spec, format!("unusable intrinsics {k:?}")));
    }
    let root = Path::new(&spec.path);
    let files: Vec<PathBuf> = if root.is_file() {
        vec![root.to_path_buf()]
    } else if root.is_dir() {
        let all = list_files(root)?;
        let n = all.len();
        let (pgm, png): (Vec<PathBuf>, Vec<PathBuf>) = all
            .into_iter()
            .filter(|p| has_ext(p, "pgm") || has_ext(p, "png"))
            .partition(|p| has_ext(p, "pgm"));
        let others = n - pgm.len() - png.len();
        let (png, not_depth) = depth_io::depth_pngs(png);
        note_left_out(spec, not_depth, others);
        let mut files: Vec<PathBuf> = pgm.into_iter().chain(png).collect();
        files.sort_by(|a, b| natural_path_cmp(a, b));
        files
    } else {
        return Err(spec_err(spec, "no such file or directory"));
    };
    if files.is_empty() {
        return Err(spec_err(spec, "no 16-bit PNG or PGM depth images found"));
    }
    Ok(Box::new(ListSource::new(
        files.into_iter().enumerate().collect(),
        move |(i, path): &(usize, PathBuf)| {
            let (width, height, depth) = if has_ext(path, "pgm") {
                let p = depth_io::load_pgm(path)?;
                (p.width, p.height, p.data)
            } else {
                depth_io::load_depth_png(path)?
            };
            let stem = depth_stem(path);
            Ok(FrameParts {
                stem: stem.clone(),
                width,
                height,
                intrinsics: k,
                depth_unit_m: scale,
                depth,
                meta: FrameMeta {
                    frame: stem.parse().ok().or(u32::try_from(*i).ok()),
                    path: Some(path.clone()),
                    ..FrameMeta::default()
                },
                truth: None,
            }
            .into_frame())
        },
    )))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::open as open_spec;

    #[test]
    fn generated_png_and_pgm() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        depth_io::write_depth_png(&d.join("2.png"), 2, 1, &[1, 2]).unwrap();
        let mut pgm = b"P5 2 1 65535\n".to_vec();
        pgm.extend_from_slice(&[0x03, 0xe8, 0x00, 0x01]);
        std::fs::write(d.join("10.pgm"), pgm).unwrap();
        image::RgbImage::new(1, 1).save(d.join("1.png")).unwrap();
        std::fs::write(d.join("3.png"), b"\x89PNG\r\n\x1a\nbroken").unwrap();
        let spec = format!("images:{}?scale=0.0001&fx=500&cy=100", d.display());
        let mut s = open_spec(&spec, &SourceOptions::default()).unwrap();
        assert_eq!(s.len_hint(), Some(3));
        let f = s.next_frame().unwrap().unwrap();
        assert_eq!(
            (f.header.stem(), f.depth.clone()),
            ("2".to_string(), vec![1, 2])
        );
        assert_eq!(f.header.depth_unit_m, 0.0001);
        assert_eq!(
            (f.header.fx, f.header.fy, f.header.cx, f.header.cy),
            (500.0, 525.0, 319.5, 100.0)
        );
        let e = s.next_frame().unwrap().unwrap_err().to_string();
        assert!(e.contains("3.png"), "{e}");
        let f = s.next_frame().unwrap().unwrap();
        assert_eq!(f.depth, vec![1000, 1]);
        assert_eq!(f.meta.frame, Some(10));

        let opts = SourceOptions {
            depth_scale: Some(0.002),
        };
        let mut s = open_spec(&format!("images:{}", d.join("10.pgm").display()), &opts).unwrap();
        assert_eq!(s.next_frame().unwrap().unwrap().header.depth_unit_m, 0.002);
        assert!(
            open_spec(
                &format!("images:{}?scale=-1", d.display()),
                &SourceOptions::default()
            )
            .is_err()
        );
        assert!(
            open_spec(
                &format!("images:{}?fx=0", d.display()),
                &SourceOptions::default()
            )
            .is_err()
        );
        assert!(
            open_spec(
                &format!("images:{}?fx=abc", d.display()),
                &SourceOptions::default()
            )
            .is_err()
        );
    }

    #[test]
    fn real_kinect_room_and_nyu_png() {
        if let Some(d) = depthflow_contract::data_or_skip("kinect-room/depth") {
            let mut s = open_spec(
                &format!("images:{}?fx=518&fy=519&cx=325.5&cy=253.5", d.display()),
                &SourceOptions::default(),
            )
            .unwrap();
            assert_eq!(s.len_hint(), Some(5));
            while let Some(f) = s.next_frame() {
                let f = f.unwrap();
                let mut v: Vec<u16> = f.depth.iter().copied().filter(|&x| x > 0).collect();
                v.sort_unstable();
                let median = v[v.len() / 2];
                println!(
                    "kinect-room {}: median {median} mm, valid {:.1}%",
                    f.header.stem(),
                    100.0 * v.len() as f64 / f.depth.len() as f64
                );
                assert!((500..6000).contains(&median));
            }
        }
        if let Some(p) = depthflow_contract::data_or_skip("nyu-v2/rawdepth.png") {
            let mut s = open_spec(
                &format!("images:{}", p.display()),
                &SourceOptions::default(),
            )
            .unwrap();
            let f = s.next_frame().unwrap().unwrap();
            assert_eq!((f.header.width, f.header.height), (560, 425));
            let mut v: Vec<u16> = f.depth.iter().copied().filter(|&x| x > 0).collect();
            v.sort_unstable();
            println!("nyu-v2 rawdepth: median {} mm", v[v.len() / 2]);
            assert!((500..6000).contains(&v[v.len() / 2]));
        }
    }
}
