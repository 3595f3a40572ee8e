//! Pieces every file source shares: natural ordering, directory walks, stems, option parsing,
//! the list-of-files source and the frame builder.

use crate::{Frame, FrameMeta, GroundTruth, Source, SourceError, SourceSpec};
use depthflow_contract::{FrameHeader, Intrinsics};
use std::cmp::Ordering;
use std::path::{Path, PathBuf};

/// Compares names the way a person counts: `2` before `10`, digit runs by value.
pub fn natural_cmp(a: &str, b: &str) -> Ordering {
    let (mut a, mut b) = (a.as_bytes(), b.as_bytes());
    // `1` vs `01`: equal values; fewer leading zeros first, but only if all else is equal
    let mut tie = Ordering::Equal;
    loop {
        match (a.first(), b.first()) {
            (None, None) => return tie,
            (None, Some(_)) => return Ordering::Less,
            (Some(_), None) => return Ordering::Greater,
            (Some(x), Some(y)) if x.is_ascii_digit() && y.is_ascii_digit() => {
                let da = a.iter().take_while(|c| c.is_ascii_digit()).count();
                let db = b.iter().take_while(|c| c.is_ascii_digit()).count();
                let ta = trim_zeros(&a[..da]);
                let tb = trim_zeros(&b[..db]);
                // longer run without leading zeros = larger number
                let ord = ta.len().cmp(&tb.len()).then_with(|| ta.cmp(tb));
                if ord != Ordering::Equal {
                    return ord;
                }
                if tie == Ordering::Equal {
                    tie = da.cmp(&db);
                }
                a = &a[da..];
                b = &b[db..];
            }
            (Some(x), Some(y)) => {
                if x != y {
                    return x.cmp(y);
                }
                a = &a[1..];
                b = &b[1..];
            }
        }
    }
}

fn trim_zeros(d: &[u8]) -> &[u8] {
    let z = d.iter().take_while(|&&c| c == b'0').count();
    &d[z..]
}

/// Natural order of whole paths, component by component.
pub fn natural_path_cmp(a: &Path, b: &Path) -> Ordering {
    let ca = a
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned());
    let cb = b
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned());
    let (va, vb): (Vec<_>, Vec<_>) = (ca.collect(), cb.collect());
    for (x, y) in va.iter().zip(vb.iter()) {
        let o = natural_cmp(x, y);
        if o != Ordering::Equal {
            return o;
        }
    }
    va.len().cmp(&vb.len())
}

/// Deepest directory nesting a walk follows (a symlink loop stops here, not in a stack overflow).
const MAX_WALK_DEPTH: usize = 16;

/// Every regular file under `root` (following symlinks), in natural path order.
pub fn walk_files(root: &Path) -> Result<Vec<PathBuf>, SourceError> {
    let mut out = Vec::new();
    walk(root, 0, &mut out)?;
    out.sort_by(|a, b| natural_path_cmp(a, b));
    Ok(out)
}

fn walk(dir: &Path, depth: usize, out: &mut Vec<PathBuf>) -> Result<(), SourceError> {
    if depth > MAX_WALK_DEPTH {
        return Ok(());
    }
    let io = |source| SourceError::Io {
        path: dir.to_path_buf(),
        source,
    };
    for entry in std::fs::read_dir(dir).map_err(io)? {
        let path = entry.map_err(io)?.path();
        // metadata() follows symlinks; a dangling link is skipped
        match std::fs::metadata(&path) {
            Ok(m) if m.is_dir() => walk(&path, depth + 1, out)?,
            Ok(m) if m.is_file() => out.push(path),
            _ => {}
        }
    }
    Ok(())
}

/// The regular files directly in `dir`, in natural order.
pub fn list_files(dir: &Path) -> Result<Vec<PathBuf>, SourceError> {
    let io = |source| SourceError::Io {
        path: dir.to_path_buf(),
        source,
    };
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(io)? {
        let path = entry.map_err(io)?.path();
        if std::fs::metadata(&path).is_ok_and(|m| m.is_file()) {
            out.push(path);
        }
    }
    out.sort_by(|a, b| natural_path_cmp(a, b));
    Ok(out)
}

pub fn file_name(p: &Path) -> String {
    p.file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

pub fn has_ext(p: &Path, ext: &str) -> bool {
    p.extension()
        .is_some_and(|e| e.to_string_lossy().eq_ignore_ascii_case(ext))
}

/// A stem that is safe as a file name on every system: `[A-Za-z0-9_-]`, anything else
/// (including `.`, so that `Path::with_extension` cannot eat part of it) becomes `_`.
pub fn safe_stem(s: &str) -> String {
    let out: String = s
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect();
    if out.is_empty() { "frame".into() } else { out }
}

/// The frame name of a depth file: its stem less a `_depth`/`-depth`/`_depthcrop` suffix.
pub fn depth_stem(p: &Path) -> String {
    let stem = p
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    for suffix in ["_depthcrop", "_depth", "-depth"] {
        if let Some(s) = stem.strip_suffix(suffix)
            && !s.is_empty()
        {
            return safe_stem(s);
        }
    }
    safe_stem(&stem)
}

/// Rejects `?key=` options the format does not know (a typo should not be silently ignored).
pub fn check_options(spec: &SourceSpec, known: &[&str]) -> Result<(), SourceError> {
    for (k, _) in &spec.options {
        if !known.contains(&k.as_str()) {
            return Err(spec_err(
                spec,
                format!(
                    "unknown option `{k}` for `{}` (known: {})",
                    spec.format,
                    if known.is_empty() {
                        "none".to_string()
                    } else {
                        known.join(", ")
                    }
                ),
            ));
        }
    }
    Ok(())
}

/// Says what a folder reader left out by design: PNGs with a sound header of another layout
/// than depth (colour frames, 8-bit masks beside the depth images) and files of other types.
/// These are not frames, so they are not counted as rejected; every depth candidate that
/// fails to load is.
pub fn note_left_out(spec: &SourceSpec, not_depth: usize, others: usize) {
    if not_depth + others > 0 {
        tracing::info!(
            "{spec}: left out {not_depth} PNG(s) that are not 16-bit depth (colour, masks) and \
             {others} file(s) of other types"
        );
    }
}

pub fn spec_err(spec: &SourceSpec, reason: impl Into<String>) -> SourceError {
    SourceError::Spec {
        spec: spec.to_string(),
        reason: reason.into(),
    }
}

/// Parses `?key=` as `T`, with a clear error.
pub fn parse_option<T: std::str::FromStr>(
    spec: &SourceSpec,
    key: &str,
) -> Result<Option<T>, SourceError> {
    match spec.option(key) {
        None => Ok(None),
        Some(v) => v
            .trim()
            .parse::<T>()
            .map(Some)
            .map_err(|_| spec_err(spec, format!("option `{key}={v}` is not a valid value"))),
    }
}

/// `?classes=a,b` as a list (empty = all).
pub fn class_list(spec: &SourceSpec) -> Vec<String> {
    spec.option("classes")
        .map(|v| {
            v.split(',')
                .map(|s| s.trim().to_string())
                .filter(|s| !s.is_empty())
                .collect()
        })
        .unwrap_or_default()
}

/// A depth unit given on the command line, validated.
pub fn unit_override(
    spec: &SourceSpec,
    opts: &crate::SourceOptions,
) -> Result<Option<f64>, SourceError> {
    match opts.depth_scale {
        Some(s) if !(s.is_finite() && s > 0.0) => Err(spec_err(
            spec,
            format!("depth scale {s} m per count is not a positive number"),
        )),
        other => Ok(other),
    }
}

/// Everything a source knows about one frame, turned into a [`Frame`].
pub struct FrameParts {
    pub stem: String,
    pub width: u32,
    pub height: u32,
    pub intrinsics: Intrinsics,
    pub depth_unit_m: f64,
    pub depth: Vec<u16>,
    pub meta: FrameMeta,
    pub truth: Option<GroundTruth>,
}

impl FrameParts {
    pub fn into_frame(self) -> Frame {
        let mut header = FrameHeader {
            width: self.width,
            height: self.height,
            depth_unit_m: self.depth_unit_m,
            capture_wall_ns: self.meta.timestamp_ns.unwrap_or(0),
            ..FrameHeader::default()
        };
        header.set_intrinsics(self.intrinsics);
        header.set_stem(&self.stem);
        Frame {
            header,
            depth: self.depth,
            meta: self.meta,
            truth: self.truth,
        }
    }
}

type LoadFn<E> = Box<dyn FnMut(&E) -> Result<Frame, SourceError> + Send>;

/// A finite, rewindable source over a list of entries loaded one at a time.
pub struct ListSource<E: Send> {
    items: Vec<E>,
    pos: usize,
    load: LoadFn<E>,
}

impl<E: Send> ListSource<E> {
    pub fn new(
        items: Vec<E>,
        load: impl FnMut(&E) -> Result<Frame, SourceError> + Send + 'static,
    ) -> Self {
        Self {
            items,
            pos: 0,
            load: Box::new(load),
        }
    }
}

impl<E: Send> Source for ListSource<E> {
    fn next_frame(&mut self) -> Option<Result<Frame, SourceError>> {
        let item = self.items.get(self.pos)?;
        // advance first: a frame that fails is skipped, the next call moves on
        self.pos += 1;
        Some((self.load)(item))
    }
    fn len_hint(&self) -> Option<usize> {
        Some(self.items.len())
    }
    fn rewind(&mut self) -> bool {
        self.pos = 0;
        true
    }
    fn skip(&mut self, n: u64) -> u64 {
        let k = (self.items.len() - self.pos).min(n.min(usize::MAX as u64) as usize);
        self.pos += k;
        k as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn natural_order() {
        let mut v = vec![
            "10.png",
            "2.png",
            "1.png",
            "01.png",
            "1_depth.png",
            "a",
            "b10",
            "b9",
        ];
        v.sort_by(|a, b| natural_cmp(a, b));
        assert_eq!(
            v,
            [
                "1.png",
                "01.png",
                "1_depth.png",
                "2.png",
                "10.png",
                "a",
                "b9",
                "b10"
            ]
        );
        assert_eq!(
            natural_cmp("99999999999999999999999", "100000000000000000000000"),
            Ordering::Less
        );
    }

    #[test]
    fn stems() {
        assert_eq!(
            depth_stem(Path::new("x/apple_1_1_12_depthcrop.png")),
            "apple_1_1_12"
        );
        assert_eq!(depth_stem(Path::new("1_depth.png")), "1");
        assert_eq!(depth_stem(Path::new("00620-depth.png")), "00620");
        assert_eq!(
            depth_stem(Path::new("1305031102.160407.png")),
            "1305031102_160407"
        );
        assert_eq!(depth_stem(Path::new("_depth.png")), "_depth");
        assert_eq!(safe_stem("a b/c"), "a_b_c");
    }
}
