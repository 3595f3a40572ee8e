//! `synthetic:SEED[?frames=N&classes=a,b&objects=N|MIN-MAX&distance=A-B&elevation=A-B&cut=F&close=G&width=&height=&noise=0|1|correlated]`:
//! rendered tabletop scenes from `depthflow-synth`, with full ground truth. Finite (`frames` per pass,
//! default 1000) so that it behaves like a dataset; `--loop` rewinds to index 0, and the same
//! seed and index always give the same frame. `distance` is the camera's range (m) to the
//! point it looks at, default 0.6-1.5. `cut` is each object's chance to be placed where
//! the image's edge cuts it, default 0 (see `SceneConfig::edge_cut_fraction`). `close`
//! stands each object G to G + 2 cm (m) from one already placed (`SceneConfig::close_gap_m`).

use crate::util::{check_options, class_list, parse_option, spec_err};
use crate::{
    Frame, FrameMeta, GroundTruth, Source, SourceError, SourceOptions, SourceSpec, TruthObject,
    TruthPlane,
};
use depthflow_contract::{FrameHeader, MAX_DIMENSION};
use depthflow_synth::{CLASSES, SceneConfig, SynthFrame, render};

/// Frames per pass unless `?frames=` says otherwise.
pub const DEFAULT_FRAMES: u64 = 1000;

pub struct SyntheticSource {
    seed: u64,
    cfg: SceneConfig,
    frames: u64,
    index: u64,
}

pub fn open(spec: &SourceSpec, opts: &SourceOptions) -> Result<Box<dyn Source>, SourceError> {
    if opts.depth_scale.is_some() {
        tracing::warn!("synthetic: --depth-scale ignored (the renderer sets its unit)");
    }
    let (seed, frames, cfg) = parse(spec)?;
    Ok(Box::new(SyntheticSource {
        seed,
        cfg,
        frames,
        index: 0,
    }))
}

/// A `synthetic:` spec's seed, frames per pass and scene configuration (validated), as
/// [`open`] reads them; `depthflow dataset synth --source` writes the same scenes to disk.
pub fn parse(spec: &SourceSpec) -> Result<(u64, u64, SceneConfig), SourceError> {
    check_options(
        spec,
        &[
            "frames",
            "classes",
            "objects",
            "distance",
            "elevation",
            "cut",
            "close",
            "width",
            "height",
            "noise",
        ],
    )?;
    let seed: u64 = spec
        .path
        .trim()
        .parse()
        .map_err(|_| spec_err(spec, "SEED must be an unsigned integer"))?;
    let frames = parse_option::<u64>(spec, "frames")?.unwrap_or(DEFAULT_FRAMES);
    if frames == 0 {
        return Err(spec_err(spec, "frames must be at least 1"));
    }
    let mut cfg = SceneConfig::default();
    let classes = class_list(spec);
    if let Some(bad) = classes.iter().find(|c| !CLASSES.contains(&c.as_str())) {
        return Err(spec_err(
            spec,
            format!("unknown class `{bad}` (known: {})", CLASSES.join(",")),
        ));
    }
    cfg.classes = classes;
    if let Some((a, b)) = parse_range::<usize>(spec, "objects")? {
        cfg.min_objects = a;
        cfg.max_objects = b;
    }
    if let Some(range) = parse_range::<f64>(spec, "distance")? {
        cfg.distance_m = range;
    }
    if let Some(range) = parse_range::<f64>(spec, "elevation")? {
        cfg.elevation_deg = Some(range);
    }
    if let Some(f) = parse_option::<f64>(spec, "cut")? {
        cfg.edge_cut_fraction = f;
    }
    if let Some(g) = parse_option::<f64>(spec, "close")? {
        cfg.close_gap_m = Some(g);
    }
    for (key, slot) in [("width", &mut cfg.width), ("height", &mut cfg.height)] {
        if let Some(v) = parse_option::<u32>(spec, key)? {
            if v == 0 || v > MAX_DIMENSION {
                return Err(spec_err(
                    spec,
                    format!("{key}={v} out of range (1..={MAX_DIMENSION})"),
                ));
            }
            *slot = v;
        }
    }
    match spec.option("noise") {
        None => {}
        Some("0") => cfg.noise = false,
        Some("1") => cfg.noise = true,
        Some("correlated") => {
            cfg.noise = true;
            cfg.noise_params = depthflow_synth::NoiseParams::correlated();
        }
        Some(v) => {
            return Err(spec_err(
                spec,
                format!("noise=`{v}` must be 0, 1 or correlated"),
            ));
        }
    }
    cfg.validate().map_err(|e| spec_err(spec, e.to_string()))?;
    Ok((seed, frames, cfg))
}

/// `key=MIN-MAX` or `key=N` (N to N), if given.
fn parse_range<T: std::str::FromStr>(
    spec: &SourceSpec,
    key: &str,
) -> Result<Option<(T, T)>, SourceError> {
    let Some(v) = spec.option(key) else {
        return Ok(None);
    };
    // A single value means exactly that value (`objects=6`), as a user would expect.
    let (a, b) = v.split_once('-').unwrap_or((v, v));
    a.trim()
        .parse()
        .ok()
        .zip(b.trim().parse().ok())
        .map(Some)
        .ok_or_else(|| spec_err(spec, format!("{key}=`{v}` must be N or MIN-MAX")))
}

/// The stem of synthetic frame `index` of `seed`.
pub fn synthetic_stem(seed: u64, index: u64) -> String {
    format!("synthetic_{seed}_{index:06}")
}

/// Turns one rendered frame into a [`Frame`], checking the renderer kept its own sizes.
pub fn frame_from_synth(seed: u64, index: u64, s: SynthFrame) -> Result<Frame, SourceError> {
    let n = s.width as usize * s.height as usize;
    if s.depth.len() != n || s.instance.len() != n {
        return Err(SourceError::Other(format!(
            "synthetic {seed}/{index}: {}x{} frame with {} depth and {} instance values",
            s.width,
            s.height,
            s.depth.len(),
            s.instance.len()
        )));
    }
    let mut header = FrameHeader {
        width: s.width,
        height: s.height,
        depth_unit_m: s.depth_unit_m,
        ..FrameHeader::default()
    };
    header.set_intrinsics(s.intrinsics);
    header.set_stem(&synthetic_stem(seed, index));
    let objects: Vec<TruthObject> = s
        .objects
        .iter()
        .map(|o| TruthObject {
            instance: o.instance,
            class_name: o.class_name.clone(),
            instance_name: None,
            bbox: o.bbox,
            center: Some(o.center),
            size: Some(o.size),
            yaw: Some(o.yaw),
        })
        .collect();
    let planes = s
        .planes
        .iter()
        .map(|p| TruthPlane {
            kind: p.kind.name().to_string(),
            coeffs: p.coeffs,
        })
        .collect();
    let category = match objects.as_slice() {
        [one] => Some(one.class_name.clone()),
        _ => None,
    };
    Ok(Frame {
        header,
        depth: s.depth,
        meta: FrameMeta {
            category,
            video: Some(s.camera.video as u32),
            frame: u32::try_from(index).ok(),
            ..FrameMeta::default()
        },
        truth: Some(GroundTruth {
            instance: Some(s.instance),
            objects,
            planes,
        }),
    })
}

impl Source for SyntheticSource {
    fn next_frame(&mut self) -> Option<Result<Frame, SourceError>> {
        if self.index >= self.frames {
            return None;
        }
        let i = self.index;
        self.index += 1;
        Some(frame_from_synth(
            self.seed,
            i,
            render(self.seed, i, &self.cfg),
        ))
    }
    fn len_hint(&self) -> Option<usize> {
        usize::try_from(self.frames).ok()
    }
    fn rewind(&mut self) -> bool {
        self.index = 0;
        true
    }
    fn skip(&mut self, n: u64) -> u64 {
        let k = n.min(self.frames - self.index.min(self.frames));
        self.index += k;
        k
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::open as open_spec;

    #[test]
    fn synthetic_frames_are_deterministic_and_finite() {
        let o = SourceOptions::default();
        let mut s = open_spec("synthetic:7?frames=3&objects=2-3&width=160&height=120", &o).unwrap();
        assert_eq!(s.len_hint(), Some(3));
        let frames: Vec<Frame> = std::iter::from_fn(|| s.next_frame())
            .map(|f| f.unwrap())
            .collect();
        assert_eq!(frames.len(), 3);
        assert_eq!(frames[1].header.stem(), "synthetic_7_000001");
        for f in &frames {
            assert_eq!((f.header.width, f.header.height), (160, 120));
            assert_eq!(f.depth.len(), 160 * 120);
            let t = f.truth.as_ref().unwrap();
            // the renderer drops objects that end up nearly hidden, so fewer than 2 may remain
            assert!(t.objects.len() <= 3, "{}", t.objects.len());
            let inst = t.instance.as_ref().unwrap();
            for o in &t.objects {
                let n = inst.iter().filter(|&&v| v == o.instance).count();
                assert!(n > 0, "object {} has no pixels", o.instance);
            }
            assert!(!t.planes.is_empty());
            f.header.validate_depth(f.depth.len()).unwrap();
        }
        assert!(s.rewind());
        let again = s.next_frame().unwrap().unwrap();
        assert_eq!(again.depth, frames[0].depth);
        assert_eq!(again.truth, frames[0].truth);

        let mut s = open_spec("synthetic:7?frames=2&classes=bowl&noise=0", &o).unwrap();
        while let Some(f) = s.next_frame() {
            for obj in f.unwrap().truth.unwrap().objects {
                assert_eq!(obj.class_name, "bowl");
            }
        }
        // The correlated sensor model: same scene and valid pixels up to the noise, other depths.
        let one = |spec: &str| {
            let mut s = open_spec(spec, &o).unwrap();
            s.next_frame().unwrap().unwrap()
        };
        let white = one("synthetic:7?frames=1&width=160&height=120&noise=1");
        let corr = one("synthetic:7?frames=1&width=160&height=120&noise=correlated");
        assert_eq!(
            white.truth.as_ref().unwrap().objects,
            corr.truth.as_ref().unwrap().objects
        );
        assert_ne!(white.depth, corr.depth);
        // The camera stands 2.5 m from a point 4 cm above the table, and the objects lie
        // within 0.25 x that distance of it in the table's plane.
        let far = one("synthetic:7?frames=1&width=160&height=120&distance=2.5-2.5");
        let objects = &far.truth.as_ref().unwrap().objects;
        assert!(!objects.is_empty());
        for o in objects {
            let c = o.center.unwrap();
            let range = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt();
            assert!((1.8..3.2).contains(&range), "{} at {range} m", o.class_name);
        }
        // `cut=1`: objects cut by the image's edge (at 160x120 their boxes reach it).
        let cut = (0..4)
            .map(|i| {
                one(&format!(
                    "synthetic:{i}?frames=1&width=160&height=120&cut=1"
                ))
            })
            .flat_map(|f| f.truth.map(|t| t.objects).unwrap_or_default())
            .filter(|o| o.bbox.x0 == 0 || o.bbox.y0 == 0 || o.bbox.x1 == 160 || o.bbox.y1 == 120)
            .count();
        assert!(cut > 0, "no object cut by the edge");
        // A single value is that value: `objects=4` puts exactly four objects in each frame.
        let four = one("synthetic:7?frames=1&width=160&height=120&objects=4");
        assert_eq!(four.truth.as_ref().unwrap().objects.len(), 4);
        for bad in [
            "synthetic:1?objects=many",
            "synthetic:x",
            "synthetic:1?frames=0",
            "synthetic:1?classes=unicorn",
            "synthetic:1?objects=3-2",
            "synthetic:1?distance=2-1",
            "synthetic:1?distance=0.1-0.2",
            "synthetic:1?distance=far",
            "synthetic:1?elevation=2-30",
            "synthetic:1?elevation=40-30",
            "synthetic:1?cut=1.5",
            "synthetic:1?cut=some",
            "synthetic:1?close=0.9",
            "synthetic:1?close=near",
            "synthetic:1?noise=2",
            "synthetic:1?width=0",
            "synthetic:1?colour=1",
        ] {
            assert!(open_spec(bad, &o).is_err(), "{bad}");
        }
    }

    /// Datasets written by `depthflow-synth` in the Washington layouts read back through the
    /// real-data readers with the renderer's boxes, exactly.
    #[test]
    fn synth_written_datasets_read_back() {
        use depthflow_contract::PixelBox;
        use depthflow_synth::{Layout, write_dataset};
        let cfg = SceneConfig {
            min_objects: 2,
            max_objects: 3,
            ..SceneConfig::default()
        };
        let frames = 3u64;
        let mut want: Vec<(String, PixelBox)> = Vec::new();
        let mut per_frame: Vec<Vec<(String, PixelBox)>> = Vec::new();
        for i in 0..frames {
            let f = render(5, i, &cfg);
            let v: Vec<_> = f
                .objects
                .iter()
                .filter(|o| o.pixel_count > 0)
                .map(|o| (o.class_name.clone(), o.bbox))
                .collect();
            want.extend(v.iter().cloned());
            per_frame.push(v);
        }
        want.sort_by(|a, b| (&a.0, a.1.x0, a.1.y0).cmp(&(&b.0, b.1.x0, b.1.y0)));
        let o = SourceOptions::default();

        let dir = tempfile::tempdir().unwrap();
        write_dataset(
            5,
            frames as usize,
            dir.path(),
            Layout::WashingtonScenes,
            &cfg,
        )
        .unwrap();
        let mut s = open_spec(&format!("washington-scenes:{}", dir.path().display()), &o).unwrap();
        let mut k = 0;
        while let Some(f) = s.next_frame() {
            let got: Vec<_> = f
                .unwrap()
                .truth
                .unwrap()
                .objects
                .into_iter()
                .map(|t| (t.class_name, t.bbox))
                .collect();
            assert_eq!(got, per_frame[k], "frame {k}");
            k += 1;
        }
        assert_eq!(k as u64, frames);

        let dir = tempfile::tempdir().unwrap();
        write_dataset(
            5,
            frames as usize,
            dir.path(),
            Layout::WashingtonObject,
            &cfg,
        )
        .unwrap();
        let mut s = open_spec(&format!("washington-object:{}", dir.path().display()), &o).unwrap();
        let mut got: Vec<(String, PixelBox)> = Vec::new();
        while let Some(f) = s.next_frame() {
            let t = f.unwrap().truth.unwrap();
            assert_eq!(t.objects.len(), 1);
            let ob = &t.objects[0];
            got.push((ob.class_name.clone(), ob.bbox));
        }
        got.sort_by(|a, b| (&a.0, a.1.x0, a.1.y0).cmp(&(&b.0, b.1.x0, b.1.y0)));
        println!("synthetic crops read back: {} objects", got.len());
        assert_eq!(got, want);
    }
}
