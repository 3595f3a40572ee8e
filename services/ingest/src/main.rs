//! The ingest process: reads a source and publishes raw depth frames (and, for synthetic
//! sources, their ground truth on the side service).

use anyhow::Context;
use clap::Parser;
use depthflow_contract::{Edge, FrameHeader, GroundTruthHeader, StageId};
use depthflow_contract::{GroundTruthObject, MAX_GT_PLANES, MAX_SEGMENTS};
use depthflow_ingest::{GroundTruth, Polled, SourceOptions};
use depthflow_runtime::{Pacer, Stage, StageArgs, init_tracing, mono_ns, wall_ns};

#[derive(Parser)]
#[command(name = "depthflow-ingest", about = "depthflow ingest stage")]
struct Args {
    #[command(flatten)]
    stage: StageArgs,
    /// Source spec FORMAT:PATH[?k=v&...]
    #[arg(long)]
    source: String,
    /// Publish this many frames, then finish.
    #[arg(long)]
    frames: Option<u64>,
    /// Start the source again at its end.
    #[arg(long = "loop")]
    looping: bool,
    /// `max` (as fast as downstream takes) or frames per second.
    #[arg(long)]
    rate: Option<String>,
    /// Pace by the recording's own time stamps.
    #[arg(long)]
    realtime: bool,
    /// Metres per count for `images:` sources.
    #[arg(long)]
    depth_scale: Option<f64>,
}

fn main() -> anyhow::Result<()> {
    init_tracing();
    let args = Args::parse();
    let mut stage = Stage::new(StageId::Ingest, &args.stage)?;
    let opts = SourceOptions {
        depth_scale: args.depth_scale,
    };
    let mut source = depthflow_ingest::open(&args.source, &opts)
        .with_context(|| format!("open source {}", args.source))?;
    let output = stage.output::<u16, FrameHeader>(Edge::RawDepth, 640 * 480)?;
    let truth = stage.output::<u16, GroundTruthHeader>(Edge::GroundTruth, 640 * 480)?;
    let mut pacer = Pacer::new(args.rate.as_deref(), args.realtime)?;
    let live = source.is_live();
    let mut sequence = 0u64;
    let mut in_pass = 0u64;
    stage.run_source(|stage| {
        if args.frames.is_some_and(|n| sequence >= n) {
            return Ok(false);
        }
        let t0 = mono_ns();
        // A live source waits in slices: between them the loop hears signals and the end of
        // the stream.
        let frame = match source.poll_frame(std::time::Duration::from_millis(100)) {
            Polled::Pending => return Ok(true),
            Polled::End => {
                if args.looping && in_pass > 0 && source.rewind() {
                    in_pass = 0;
                    pacer.restart();
                    return Ok(true);
                }
                return Ok(false);
            }
            Polled::Frame(Err(e)) => {
                tracing::warn!("skipped: {e}");
                stage.stats_mut().rejected += 1;
                return Ok(true);
            }
            Polled::Frame(Ok(f)) => f,
        };
        in_pass += 1;
        let mut header = frame.header;
        if let Err(e) = header.validate_depth(frame.depth.len()) {
            tracing::warn!("skipped {}: {e}", header.stem());
            stage.stats_mut().rejected += 1;
            return Ok(true);
        }
        // Pacing is the source's idle time, not work: a frame counts as captured when the
        // pacer releases it, minus the time spent reading it. Otherwise a 15 Hz replay would
        // add up to 66 ms of sleep to the ingest latency and to every end-to-end figure. A
        // live source's wait for the next frame is idle time too: its frame counts from its
        // arrival, and end-to-end from the camera's stamp (see `live_capture_ns`).
        let read_ns = if live {
            0
        } else {
            mono_ns().saturating_sub(t0)
        };
        if !pacer.wait(stage, frame.meta.timestamp_ns) {
            return Ok(false);
        }
        let t0 = mono_ns().saturating_sub(read_ns);
        header.sequence = sequence;
        header.capture_mono_ns = if live {
            live_capture_ns(header.capture_wall_ns, t0)
        } else {
            t0
        };
        if header.capture_wall_ns == 0 {
            header.capture_wall_ns = wall_ns();
        }
        if let Some(gt) = &frame.truth {
            header.flags |= depthflow_contract::FLAG_HAS_GROUND_TRUTH;
            if let Some(instance) = &gt.instance {
                let gh = ground_truth_header(&header, gt);
                // A side service, not a frame of the stream: not counted in the stats.
                truth.send_untracked(&header, instance.len(), |h, out| {
                    let frame = h.frame;
                    *h = gh;
                    h.frame = frame;
                    out.copy_from_slice(instance);
                })?;
            }
        }
        output.send_with(stage, &header, t0, frame.depth.len(), |_, out| {
            out.copy_from_slice(&frame.depth);
            Ok::<(), std::convert::Infallible>(())
        })?;
        sequence += 1;
        Ok(true)
    })
}

/// The monotonic capture time of a live frame stamped `stamp_wall_ns` by its camera, which
/// arrived at `arrived_ns`: its age by the wall clock taken off the arrival, so end-to-end
/// latency runs from the camera's capture. A stamp from the future or older than 5 s (another
/// host's clock, a replayed recording) says nothing about this host's clock: then the frame
/// counts from its arrival.
fn live_capture_ns(stamp_wall_ns: u64, arrived_ns: u64) -> u64 {
    let now_wall = wall_ns();
    let age = now_wall.checked_sub(stamp_wall_ns).unwrap_or(u64::MAX);
    if age <= 5_000_000_000 {
        mono_ns().saturating_sub(age).min(arrived_ns)
    } else {
        arrived_ns
    }
}

/// The contract's fixed-size form of a frame's ground truth (objects beyond
/// [`MAX_SEGMENTS`] and planes beyond [`MAX_GT_PLANES`] are left out).
fn ground_truth_header(frame: &FrameHeader, gt: &GroundTruth) -> GroundTruthHeader {
    let mut h = GroundTruthHeader {
        frame: *frame,
        ..Default::default()
    };
    for (slot, o) in h
        .objects
        .iter_mut()
        .zip(gt.objects.iter().take(MAX_SEGMENTS))
    {
        let mut g = GroundTruthObject {
            instance: o.instance as u32,
            class_id: depthflow_synth::class_id(&o.class_name).unwrap_or(-1),
            bbox: o.bbox,
            center: o.center.unwrap_or_default(),
            size: o.size.unwrap_or_default(),
            yaw: o.yaw.unwrap_or_default(),
            ..Default::default()
        };
        depthflow_contract::write_fixed_str(&mut g.class_name, &o.class_name);
        *slot = g;
        h.object_count += 1;
    }
    for (i, p) in gt.planes.iter().take(MAX_GT_PLANES).enumerate() {
        h.planes[i] = p.coeffs.map(|c| c as f32);
        h.plane_kinds[i] = match p.kind.as_str() {
            "floor" => 0,
            "table" => 1,
            _ => 2,
        };
        h.plane_count += 1;
    }
    h
}
