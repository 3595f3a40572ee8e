//! Reading and writing depth images: 16-bit PNG, binary PGM, and the header probe that tells a
//! depth PNG from a colour one without decoding it.

use crate::SourceError;
use depthflow_contract::MAX_DIMENSION;
use image::{DynamicImage, ImageBuffer, ImageFormat, Luma};
use std::path::Path;

fn file_err(path: &Path, reason: impl Into<String>) -> SourceError {
    SourceError::File {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

fn read_bytes(path: &Path) -> Result<Vec<u8>, SourceError> {
    std::fs::read(path).map_err(|source| SourceError::Io {
        path: path.to_path_buf(),
        source,
    })
}

fn check_dims(path: &Path, w: u32, h: u32) -> Result<(), SourceError> {
    if w == 0 || h == 0 || w > MAX_DIMENSION || h > MAX_DIMENSION {
        return Err(file_err(
            path,
            format!("image size {w}x{h} is out of range (1..={MAX_DIMENSION})"),
        ));
    }
    Ok(())
}

/// What a PNG's IHDR chunk says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PngInfo {
    pub width: u32,
    pub height: u32,
    pub bit_depth: u8,
    /// PNG colour type: 0 grey, 2 RGB, 3 palette, 4 grey+alpha, 6 RGBA.
    pub color_type: u8,
}

impl PngInfo {
    /// 16-bit single-channel grey: the only PNG layout depth maps come in.
    pub fn is_depth(&self) -> bool {
        self.bit_depth == 16 && self.color_type == 0
    }
}

/// Reads only the first 26 bytes of a PNG (signature + IHDR), so a folder of thousands of
/// frames can be sorted into depth and colour cheaply.
pub fn probe_png(path: &Path) -> Result<PngInfo, SourceError> {
    use std::io::Read;
    let mut f = std::fs::File::open(path).map_err(|source| SourceError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut b = [0u8; 26];
    f.read_exact(&mut b)
        .map_err(|_| file_err(path, "too short for a PNG header"))?;
    parse_png_header(&b).ok_or_else(|| file_err(path, "not a PNG (bad signature or IHDR)"))
}

fn parse_png_header(b: &[u8; 26]) -> Option<PngInfo> {
    const SIG: [u8; 8] = [0x89, b'P', b'N', b'G', 0x0d, 0x0a, 0x1a, 0x0a];
    if b[..8] != SIG || &b[12..16] != b"IHDR" {
        return None;
    }
    let be = |i: usize| u32::from_be_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
    Some(PngInfo {
        width: be(16),
        height: be(20),
        bit_depth: b[24],
        color_type: b[25],
    })
}

/// Loads a 16-bit grey PNG as `(width, height, counts)`. Any other layout is an error naming
/// the file and what it found (a colour image handed over as depth is a mistake, not data).
pub fn load_depth_png(path: &Path) -> Result<(u32, u32, Vec<u16>), SourceError> {
    let bytes = read_bytes(path)?;
    let img = image::load_from_memory_with_format(&bytes, ImageFormat::Png)
        .map_err(|e| file_err(path, format!("cannot decode PNG: {e}")))?;
    match img {
        DynamicImage::ImageLuma16(buf) => {
            let (w, h) = buf.dimensions();
            check_dims(path, w, h)?;
            Ok((w, h, buf.into_raw()))
        }
        other => Err(file_err(
            path,
            format!("not a 16-bit grey depth PNG (found {:?})", other.color()),
        )),
    }
}

/// Loads a mask PNG (1/8/16-bit grey, with or without alpha; a colour mask is read through its
/// luma) as `(width, height, pixel != 0)`.
pub fn load_mask_png(path: &Path) -> Result<(u32, u32, Vec<bool>), SourceError> {
    let bytes = read_bytes(path)?;
    let img = image::load_from_memory_with_format(&bytes, ImageFormat::Png)
        .map_err(|e| file_err(path, format!("cannot decode PNG: {e}")))?;
    let (w, h) = (img.width(), img.height());
    check_dims(path, w, h)?;
    let mask = match img {
        DynamicImage::ImageLuma16(buf) => buf.into_raw().into_iter().map(|v| v != 0).collect(),
        other => other
            .into_luma8()
            .into_raw()
            .into_iter()
            .map(|v| v != 0)
            .collect(),
    };
    Ok((w, h, mask))
}

/// Writes counts as a 16-bit grey PNG (the layout every reader here accepts).
pub fn write_depth_png(
    path: &Path,
    width: u32,
    height: u32,
    depth: &[u16],
) -> Result<(), SourceError> {
    if depth.len() != width as usize * height as usize {
        return Err(file_err(
            path,
            format!("{} depth values for a {width}x{height} image", depth.len()),
        ));
    }
    let buf: ImageBuffer<Luma<u16>, Vec<u16>> =
        ImageBuffer::from_raw(width, height, depth.to_vec())
            .ok_or_else(|| file_err(path, "buffer does not match the image size"))?;
    buf.save_with_format(path, ImageFormat::Png)
        .map_err(|e| file_err(path, format!("cannot write PNG: {e}")))
}

/// A decoded binary PGM (P5).
#[derive(Debug, Clone, PartialEq)]
pub struct Pgm {
    pub width: u32,
    pub height: u32,
    pub maxval: u16,
    /// Samples as the file's bytes say when read big-endian (the PGM spec) for maxval > 255,
    /// or one byte per sample otherwise.
    pub data: Vec<u16>,
    /// The raw sample bytes (for formats such as NYU raw that ignore the spec's byte order).
    pub raw: Vec<u8>,
}

/// Reads a binary PGM (P5) file.
pub fn load_pgm(path: &Path) -> Result<Pgm, SourceError> {
    let bytes = read_bytes(path)?;
    parse_pgm(&bytes).map_err(|reason| file_err(path, reason))
}

/// Parses P5 bytes. Only the first image of a multi-image file is read.
pub fn parse_pgm(b: &[u8]) -> Result<Pgm, String> {
    if b.len() < 2 || &b[..2] != b"P5" {
        return Err("not a binary PGM (magic is not P5)".into());
    }
    let mut pos = 2;
    let mut fields = [0u32; 3];
    for (i, field) in fields.iter_mut().enumerate() {
        // whitespace and `#` comments may stand between header fields
        loop {
            match b.get(pos) {
                Some(c) if c.is_ascii_whitespace() => pos += 1,
                Some(b'#') => {
                    while let Some(&c) = b.get(pos) {
                        pos += 1;
                        if c == b'\n' || c == b'\r' {
                            break;
                        }
                    }
                }
                _ => break,
            }
        }
        let start = pos;
        while b.get(pos).is_some_and(|c| c.is_ascii_digit()) {
            pos += 1;
        }
        let name = ["width", "height", "maxval"][i];
        let text = std::str::from_utf8(&b[start..pos]).unwrap_or("");
        *field = text
            .parse::<u32>()
            .map_err(|_| format!("PGM header: bad {name}"))?;
    }
    // exactly one whitespace byte separates the header from the samples
    if !b.get(pos).is_some_and(|c| c.is_ascii_whitespace()) {
        return Err("PGM header: no whitespace after maxval".into());
    }
    pos += 1;
    let [w, h, maxval] = fields;
    if w == 0 || h == 0 || w > MAX_DIMENSION || h > MAX_DIMENSION {
        return Err(format!(
            "PGM size {w}x{h} is out of range (1..={MAX_DIMENSION})"
        ));
    }
    if maxval == 0 || maxval > 65535 {
        return Err(format!("PGM maxval {maxval} is out of range (1..=65535)"));
    }
    let n = w as usize * h as usize;
    let bps = if maxval > 255 { 2 } else { 1 };
    let need = n * bps;
    let raw = b
        .get(pos..pos + need)
        .ok_or_else(|| {
            format!(
                "PGM data truncated: {} bytes, {w}x{h}x{bps} needs {need}",
                b.len() - pos
            )
        })?
        .to_vec();
    let data = if bps == 2 {
        raw.chunks_exact(2)
            .map(|c| u16::from_be_bytes([c[0], c[1]]))
            .collect()
    } else {
        raw.iter().map(|&v| v as u16).collect()
    };
    Ok(Pgm {
        width: w,
        height: h,
        maxval: maxval as u16,
        data,
        raw,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_round_trip_and_probe() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d.png");
        let depth: Vec<u16> = (0..12u16).map(|v| v * 5000 + 1).collect();
        write_depth_png(&p, 4, 3, &depth).unwrap();
        assert_eq!(load_depth_png(&p).unwrap(), (4, 3, depth));
        let info = probe_png(&p).unwrap();
        assert!(info.is_depth());
        assert_eq!((info.width, info.height), (4, 3));
        assert!(write_depth_png(&p, 5, 3, &[0; 12]).is_err());
    }

    #[test]
    fn colour_png_is_not_depth() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.png");
        image::RgbImage::new(3, 2).save(&p).unwrap();
        assert!(!probe_png(&p).unwrap().is_depth());
        let e = load_depth_png(&p).unwrap_err().to_string();
        assert!(e.contains("c.png") && e.contains("not a 16-bit"), "{e}");
    }

    #[test]
    fn pgm_parses_and_rejects() {
        let mut b = b"P5\n# comment\n2 1\n65535\n".to_vec();
        b.extend_from_slice(&[0x01, 0x02, 0xff, 0x00]);
        let p = parse_pgm(&b).unwrap();
        assert_eq!((p.width, p.height, p.maxval), (2, 1, 65535));
        assert_eq!(p.data, vec![0x0102, 0xff00]);
        let p8 = parse_pgm(b"P5 2 1 255 \x07\x08").unwrap();
        assert_eq!(p8.data, vec![7, 8]);
        assert!(
            parse_pgm(&b[..b.len() - 1])
                .unwrap_err()
                .contains("truncated")
        );
        assert!(parse_pgm(b"P2 1 1 255 0").is_err());
        assert!(parse_pgm(b"P5 0 1 255 ").is_err());
        assert!(parse_pgm(b"P5 1 1 70000 \0\0").is_err());
        assert!(parse_pgm(b"P5 1 1").is_err());
        assert!(parse_pgm(b"P5").is_err());
    }
}
