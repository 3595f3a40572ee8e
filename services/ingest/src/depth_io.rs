//! Reading and writing depth images: 16-bit PNG, binary PGM, and the header probe that tells a
//! depth PNG from a colour one without decoding it.

use crate::SourceError;
use depthflow_contract::MAX_DIMENSION;
use image::{DynamicImage, ImageBuffer, ImageFormat, Luma};
use std::path::{Path, PathBuf};

fn file_err(path: &Path, reason: impl Into<String>) -> SourceError {
    SourceError::File {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// Largest image file read (a MAX_DIMENSION square of 16-bit samples, stored raw, is 128 MiB).
const MAX_FILE_BYTES: u64 = 256 << 20;

/// Reads a frame's file: a regular file of at most [`MAX_FILE_BYTES`] (a path that names a
/// device or a pipe, e.g. in a `depth.txt`, would block the reader forever).
pub(crate) fn read_bytes(path: &Path) -> Result<Vec<u8>, SourceError> {
    let io = |source| SourceError::Io {
        path: path.to_path_buf(),
        source,
    };
    let meta = std::fs::metadata(path).map_err(io)?;
    if !meta.is_file() {
        return Err(file_err(path, "not a regular file"));
    }
    if meta.len() > MAX_FILE_BYTES {
        return Err(file_err(
            path,
            format!(
                "{} bytes is more than an image file holds ({MAX_FILE_BYTES})",
                meta.len()
            ),
        ));
    }
    std::fs::read(path).map_err(io)
}

fn check_size(w: u32, h: u32) -> Result<(), String> {
    if w == 0 || h == 0 || w > MAX_DIMENSION || h > MAX_DIMENSION {
        return Err(format!(
            "image size {w}x{h} is out of range (1..={MAX_DIMENSION})"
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

/// Reads only the signature and the IHDR chunk of a PNG (33 bytes), so a folder of thousands
/// of frames can be sorted into depth and colour cheaply. The IHDR's length and CRC are
/// checked and so is its layout (a colour type with a bit depth the PNG standard allows): a
/// corrupt header is an error, so the file is reported as a bad frame instead of being taken
/// for a colour image and left out without a word.
pub fn probe_png(path: &Path) -> Result<PngInfo, SourceError> {
    use std::io::Read;
    let mut f = std::fs::File::open(path).map_err(|source| SourceError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut b = [0u8; 33];
    f.read_exact(&mut b)
        .map_err(|_| file_err(path, "too short for a PNG header"))?;
    parse_png_header(&b).map_err(|reason| file_err(path, reason))
}

/// Signature and IHDR chunk: `b[8..12]` length 13, `b[12..16]` `IHDR`, `b[16..29]` the
/// fields, `b[29..33]` the CRC of type and fields.
pub fn parse_png_header(b: &[u8; 33]) -> Result<PngInfo, String> {
    const SIG: [u8; 8] = [0x89, b'P', b'N', b'G', 0x0d, 0x0a, 0x1a, 0x0a];
    let be = |i: usize| u32::from_be_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
    if b[..8] != SIG {
        return Err("not a PNG (bad signature)".into());
    }
    if &b[12..16] != b"IHDR" || be(8) != 13 {
        return Err("PNG header: first chunk is not a 13-byte IHDR".into());
    }
    let mut crc = flate2::Crc::new();
    crc.update(&b[12..29]);
    if crc.sum() != be(29) {
        return Err("PNG header: IHDR CRC mismatch (corrupt file)".into());
    }
    let info = PngInfo {
        width: be(16),
        height: be(20),
        bit_depth: b[24],
        color_type: b[25],
    };
    let allowed: &[u8] = match info.color_type {
        0 => &[1, 2, 4, 8, 16],
        3 => &[1, 2, 4, 8],
        2 | 4 | 6 => &[8, 16],
        _ => &[],
    };
    if !allowed.contains(&info.bit_depth) {
        return Err(format!(
            "PNG header: colour type {} with bit depth {} is not a PNG layout",
            info.color_type, info.bit_depth
        ));
    }
    if info.width == 0 || info.height == 0 {
        return Err(format!(
            "PNG header: image size {}x{}",
            info.width, info.height
        ));
    }
    Ok(info)
}

/// The PNGs among `files` that hold depth (16-bit grey). A PNG with a sound header of another
/// layout (colour, palette, grey with alpha, 8-bit grey: the RGB frames and masks datasets
/// keep beside their depth) is left out by design; one whose header cannot be read or is
/// corrupt stays in, so that reading it reports the error for that frame and counts it.
/// Returns the kept files and how many were left out as images of another kind.
pub fn depth_pngs(files: impl IntoIterator<Item = PathBuf>) -> (Vec<PathBuf>, usize) {
    let mut other = 0;
    let kept = files
        .into_iter()
        .filter(|p| match probe_png(p) {
            Ok(info) if !info.is_depth() => {
                tracing::debug!(path = %p.display(), ?info, "not a depth PNG: left out");
                other += 1;
                false
            }
            _ => true,
        })
        .collect();
    (kept, other)
}

/// Loads a 16-bit grey PNG as `(width, height, counts)`. Any other layout is an error naming
/// the file and what it found (a colour image handed over as depth is a mistake, not data).
pub fn load_depth_png(path: &Path) -> Result<(u32, u32, Vec<u16>), SourceError> {
    decode_depth_png(&read_bytes(path)?).map_err(|reason| file_err(path, reason))
}

/// Decodes a PNG with the frame size limits applied before any pixel buffer is allocated
/// (a corrupt or hostile header must not size a huge buffer).
fn decode_png(bytes: &[u8]) -> Result<DynamicImage, String> {
    let mut reader = image::ImageReader::with_format(std::io::Cursor::new(bytes), ImageFormat::Png);
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(MAX_DIMENSION);
    limits.max_image_height = Some(MAX_DIMENSION);
    // a MAX_DIMENSION square of 16-bit RGBA, the largest layout decoded before it is refused
    limits.max_alloc = Some(MAX_DIMENSION as u64 * MAX_DIMENSION as u64 * 8);
    reader.limits(limits);
    reader
        .decode()
        .map_err(|e| format!("cannot decode PNG: {e}"))
}

/// [`load_depth_png`] on the file's bytes; the error is the reason alone.
pub fn decode_depth_png(bytes: &[u8]) -> Result<(u32, u32, Vec<u16>), String> {
    match decode_png(bytes)? {
        DynamicImage::ImageLuma16(buf) => {
            let (w, h) = buf.dimensions();
            check_size(w, h)?;
            Ok((w, h, buf.into_raw()))
        }
        other => Err(format!(
            "not a 16-bit grey depth PNG (found {:?})",
            other.color()
        )),
    }
}

/// Loads a mask PNG (1/8/16-bit grey, with or without alpha; a colour mask is read through its
/// luma) as `(width, height, pixel != 0)`.
pub fn load_mask_png(path: &Path) -> Result<(u32, u32, Vec<bool>), SourceError> {
    decode_mask_png(&read_bytes(path)?).map_err(|reason| file_err(path, reason))
}

/// [`load_mask_png`] on the file's bytes.
pub fn decode_mask_png(bytes: &[u8]) -> Result<(u32, u32, Vec<bool>), String> {
    let img = decode_png(bytes)?;
    let (w, h) = (img.width(), img.height());
    check_size(w, h)?;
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
