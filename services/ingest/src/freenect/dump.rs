//! `fakenect` dumps: the layout libfreenect's recorder (`fakenect-record`) writes and its
//! player (`fakenect DUMP_DIR program args`) replays through the real libfreenect API.
//!
//! A dump is a folder with `INDEX.txt`, one file name per line in recording order, and the
//! files it names: `d-<host time, s>-<device timestamp>.pgm` for depth (a one-line
//! `P5 640 480 65535` header, then 640 x 480 raw 11-bit disparities, 16 bits each in the
//! host's byte order, little-endian here), `r-...ppm` for colour, `a-...dump` for the
//! accelerometer. The player reads one line per `freenect_process_events`, sleeps by the
//! host times, calls the depth callback with the pixels after the header and the device
//! timestamp of the name, and returns -1 after the last line. It never checks a file's size
//! and ends the process (`exit(1)`) on a file it cannot open, so [`check`] does that first.

use super::{FRAME_H, FRAME_W, RAW_NO_VALUE};
use crate::nyu::disparity_to_mm;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Bytes of one depth frame's pixels (`freenect_find_depth_mode(MEDIUM, 11BIT).bytes`).
pub const DEPTH_BYTES: usize = FRAME_W * FRAME_H * 2;

/// Writes a dump the way `fakenect-record` does.
pub struct DumpWriter {
    dir: PathBuf,
    index: std::fs::File,
}

impl DumpWriter {
    /// Creates `dir` (if needed) and a fresh `INDEX.txt` in it.
    pub fn create(dir: &Path) -> std::io::Result<DumpWriter> {
        std::fs::create_dir_all(dir)?;
        let index = std::fs::File::create(dir.join("INDEX.txt"))?;
        Ok(DumpWriter {
            dir: dir.to_path_buf(),
            index,
        })
    }

    /// Appends one depth frame: `raw` holds 640 x 480 disparities (2047 = no reading),
    /// `time_s` the host time of the recording (the player paces by it), `timestamp` the
    /// device's 60 MHz clock. Returns the file written.
    pub fn depth(&mut self, time_s: f64, timestamp: u32, raw: &[u16]) -> std::io::Result<PathBuf> {
        if raw.len() != FRAME_W * FRAME_H {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                format!(
                    "{} pixels, a Kinect frame has {}",
                    raw.len(),
                    FRAME_W * FRAME_H
                ),
            ));
        }
        // `%f` of the recorder: six decimals.
        let name = format!("d-{time_s:.6}-{timestamp}.pgm");
        let mut bytes = format!("P5 {FRAME_W} {FRAME_H} 65535\n").into_bytes();
        bytes.reserve(DEPTH_BYTES);
        for v in raw {
            bytes.extend_from_slice(&v.to_ne_bytes());
        }
        let path = self.dir.join(&name);
        std::fs::write(&path, &bytes)?;
        writeln!(self.index, "{name}")?;
        Ok(path)
    }
}

/// The disparity that [`disparity_to_mm`] (the model the player's frames are read with)
/// maps nearest to `mm`; [`RAW_NO_VALUE`] for 0 and for depths no disparity reaches
/// (nearer than 0.322 m, beyond 10 m). For writing dumps from millimetre recordings.
pub fn mm_to_disparity(mm: u16) -> u16 {
    if mm == 0 {
        return RAW_NO_VALUE;
    }
    // metres = 351.3 / (1092.5 - d)  <=>  d = 1092.5 - 351.3 / metres
    let guess = (1092.5 - 351.3 / (mm as f64 / 1000.0)).round();
    if !(-1.0..=RAW_NO_VALUE as f64).contains(&guess) {
        return RAW_NO_VALUE;
    }
    let guess = guess as i64;
    let mut best = (u32::MAX, RAW_NO_VALUE);
    for d in (guess - 1).max(0)..=(guess + 1).min(RAW_NO_VALUE as i64 - 1) {
        let back = disparity_to_mm(d as u16);
        if back == 0 {
            continue;
        }
        let err = (back as i32 - mm as i32).unsigned_abs();
        if err < best.0 {
            best = (err, d as u16);
        }
    }
    best.1
}

/// Why a dump would make the player fail or read past a file's end.
#[derive(Debug, thiserror::Error)]
#[error("fakenect dump {}: {reason}", dir.display())]
pub struct DumpError {
    pub dir: PathBuf,
    pub reason: String,
}

/// Checks a dump before the player reads it: `INDEX.txt` exists, every file it names
/// exists, and every depth file holds a one-line header and exactly [`DEPTH_BYTES`] after
/// it. Returns the number of depth frames.
pub fn check(dir: &Path) -> Result<usize, DumpError> {
    let err = |reason: String| DumpError {
        dir: dir.to_path_buf(),
        reason,
    };
    let index = dir.join("INDEX.txt");
    let text = std::fs::read(&index).map_err(|e| err(format!("INDEX.txt: {e}")))?;
    let mut depth = 0;
    for (n, line) in text.split(|&b| b == b'\n').enumerate() {
        if line.is_empty() {
            continue;
        }
        let name = String::from_utf8_lossy(line);
        let path = dir.join(name.as_ref());
        let meta = std::fs::metadata(&path)
            .map_err(|e| err(format!("INDEX.txt line {}: {name}: {e}", n + 1)))?;
        if line.first() != Some(&b'd') {
            continue;
        }
        // The player opens the file, skips to the first newline and copies DEPTH_BYTES.
        let head = read_head(&path).map_err(|e| err(format!("{name}: {e}")))?;
        let Some(nl) = head.iter().position(|&b| b == b'\n') else {
            return Err(err(format!("{name}: no one-line PGM header")));
        };
        let body = meta.len().saturating_sub(nl as u64 + 1);
        if body != DEPTH_BYTES as u64 {
            return Err(err(format!(
                "{name}: {body} bytes after the header, a 640x480 11-bit frame has {DEPTH_BYTES}"
            )));
        }
        depth += 1;
    }
    Ok(depth)
}

fn read_head(path: &Path) -> std::io::Result<Vec<u8>> {
    use std::io::Read;
    let mut head = vec![0u8; 64];
    let mut f = std::fs::File::open(path)?;
    let mut n = 0;
    while n < head.len() {
        match f.read(&mut head[n..])? {
            0 => break,
            k => n += k,
        }
    }
    head.truncate(n);
    Ok(head)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn millimetres_round_trip_within_a_disparity_step() {
        assert_eq!(mm_to_disparity(0), RAW_NO_VALUE);
        assert_eq!(mm_to_disparity(200), RAW_NO_VALUE);
        assert_eq!(mm_to_disparity(12_000), RAW_NO_VALUE);
        for mm in (400..9_000u16).step_by(7) {
            let d = mm_to_disparity(mm);
            assert!(d < RAW_NO_VALUE, "{mm}");
            let back = disparity_to_mm(d) as f64;
            // half the depth step of one disparity count: z^2 / 351.3 / 2 (mm, z in m)
            let z = mm as f64 / 1000.0;
            let half_step = z * z / 351.3 * 1000.0 / 2.0 + 1.0;
            assert!(
                (back - mm as f64).abs() <= half_step,
                "{mm} -> {d} -> {back}"
            );
            // and a model depth comes back exactly
            let b = disparity_to_mm(d);
            assert_eq!(disparity_to_mm(mm_to_disparity(b)), b, "{mm}");
        }
    }

    #[test]
    fn dump_layout_is_checked() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = DumpWriter::create(dir.path()).unwrap();
        let raw = vec![700u16; FRAME_W * FRAME_H];
        let p = w.depth(1.5, 123, &raw).unwrap();
        assert_eq!(p.file_name().unwrap(), "d-1.500000-123.pgm");
        w.depth(1.533333, 2_000_123, &raw).unwrap();
        assert_eq!(check(dir.path()).unwrap(), 2);
        let index = std::fs::read_to_string(dir.path().join("INDEX.txt")).unwrap();
        assert_eq!(index, "d-1.500000-123.pgm\nd-1.533333-2000123.pgm\n");
        let bytes = std::fs::read(&p).unwrap();
        assert!(bytes.starts_with(b"P5 640 480 65535\n"));
        assert_eq!(bytes.len(), 17 + DEPTH_BYTES);
        // a short frame and a missing file are named
        std::fs::write(&p, &bytes[..bytes.len() - 2]).unwrap();
        let e = check(dir.path()).unwrap_err().to_string();
        assert!(
            e.contains("d-1.500000-123.pgm") && e.contains("614398"),
            "{e}"
        );
        std::fs::remove_file(&p).unwrap();
        let e = check(dir.path()).unwrap_err().to_string();
        assert!(e.contains("line 1"), "{e}");
        assert!(w.depth(0.0, 0, &raw[1..]).is_err());
        let e = check(&dir.path().join("none")).unwrap_err().to_string();
        assert!(e.contains("INDEX.txt"), "{e}");
    }
}
