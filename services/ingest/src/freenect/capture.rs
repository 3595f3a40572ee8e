//! The capture thread, over any [`Backend`] (libfreenect's, or a test's), and the
//! [`Source`] that hands its frames to ingest.

use super::{DepthTable, FRAME_H, FRAME_W, Overrides, TICKS_PER_SECOND};
use crate::{Frame, FrameMeta, Source, SourceError};
use depthflow_contract::Intrinsics;

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

/// What an opened device gives.
#[derive(Debug, Clone)]
pub(crate) struct Opened {
    pub table: DepthTable,
    pub intrinsics: Intrinsics,
    /// A recording player (it waits for the graph, and its end ends the stream), not a device.
    pub player: bool,
    /// For the log: what was opened, how depth is converted.
    pub description: String,
}

/// One turn of a backend's event loop.
#[derive(Debug)]
pub(crate) enum Pump {
    /// A depth frame: 640 x 480 disparities, the device clock, the host's wall and monotonic
    /// clocks when it arrived.
    Frame {
        raw: Vec<u16>,
        stamp: u32,
        wall_ns: u64,
        mono_ns: u64,
    },
    /// Nothing this turn (at most ~100 ms).
    Idle,
    /// The device stopped answering.
    Lost(String),
    /// A player reached the end of its recording.
    End,
}

/// A device behind libfreenect's API. All calls come from the capture thread.
pub(crate) trait Backend {
    fn open(&mut self) -> Result<Opened, String>;
    fn pump(&mut self) -> Pump;
    fn close(&mut self);
}

/// Timings of the capture thread.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Policy {
    /// Frames held for ingest; a device drops the oldest beyond.
    pub queue: usize,
    /// A device that delivers no frame for this long is taken as gone.
    pub stall: Duration,
    pub backoff: Duration,
    pub backoff_max: Duration,
    /// How often a long absence or dropped frames are logged.
    pub report_every: Duration,
}

impl Default for Policy {
    fn default() -> Self {
        Policy {
            queue: 2,
            stall: Duration::from_secs(3),
            backoff: Duration::from_millis(250),
            backoff_max: Duration::from_secs(5),
            report_every: Duration::from_secs(60),
        }
    }
}

struct Captured {
    depth: Vec<u16>,
    stamp: u32,
    wall_ns: u64,
    mono_ns: u64,
    intrinsics: Intrinsics,
    /// Which connection it came from (the device clock restarts with each).
    session: u32,
}

#[derive(Default)]
struct Queue {
    frames: VecDeque<Captured>,
    /// Set when the capture thread is done.
    ended: bool,
    dropped: u64,
    reconnects: u64,
}

struct Shared {
    queue: Mutex<Queue>,
    cond: Condvar,
    stop: AtomicBool,
}

impl Shared {
    fn lock(&self) -> std::sync::MutexGuard<'_, Queue> {
        // A panic while holding the lock cannot leave the queue inconsistent (plain pushes
        // and pops), so a poisoned lock is used as it is.
        self.queue.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn stopped(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    /// Sleeps up to `d`; false if asked to stop meanwhile.
    fn sleep(&self, d: Duration) -> bool {
        let until = Instant::now() + d;
        let mut q = self.lock();
        loop {
            if self.stopped() {
                return false;
            }
            let left = until.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return true;
            }
            q = self
                .cond
                .wait_timeout(q, left.min(Duration::from_millis(100)))
                .unwrap_or_else(|p| p.into_inner())
                .0;
        }
    }
}

/// The Kinect as a [`Source`].
pub(crate) struct FreenectSource {
    shared: Arc<Shared>,
    thread: Option<std::thread::JoinHandle<()>>,
    index: u32,
    overrides: Overrides,
    frames: u32,
    clock: Unwrap,
}

impl FreenectSource {
    /// Opens the device on a capture thread of its own (`make` builds the backend there) and
    /// returns once it is streaming, or with the reason it could not be opened.
    pub(crate) fn start<B, F>(
        make: F,
        index: u32,
        overrides: Overrides,
        policy: Policy,
    ) -> Result<FreenectSource, String>
    where
        B: Backend,
        F: FnOnce() -> B + Send + 'static,
    {
        let shared = Arc::new(Shared {
            queue: Mutex::new(Queue::default()),
            cond: Condvar::new(),
            stop: AtomicBool::new(false),
        });
        let (tx, rx) = std::sync::mpsc::channel::<Result<(), String>>();
        let s = shared.clone();
        let thread = std::thread::Builder::new()
            .name(format!("freenect{index}"))
            .spawn(move || {
                let mut backend = make();
                match backend.open() {
                    Err(e) => {
                        let _ = tx.send(Err(e));
                    }
                    Ok(opened) => {
                        tracing::info!("freenect:{index}: {}", opened.description);
                        let _ = tx.send(Ok(()));
                        capture(&mut backend, opened, &s, policy, index);
                        backend.close();
                    }
                }
                s.lock().ended = true;
                s.cond.notify_all();
            })
            .map_err(|e| format!("cannot start the capture thread: {e}"))?;
        let ok = rx
            .recv()
            .unwrap_or_else(|_| Err("the capture thread ended before opening the device".into()));
        let mut source = FreenectSource {
            shared,
            thread: Some(thread),
            index,
            overrides,
            frames: 0,
            clock: Unwrap::default(),
        };
        match ok {
            Ok(()) => Ok(source),
            Err(e) => {
                source.stop();
                Err(e)
            }
        }
    }

    fn stop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        self.shared.cond.notify_all();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }

    fn frame(&mut self, c: Captured) -> Frame {
        let n = self.frames;
        self.frames = self.frames.wrapping_add(1);
        let ticks = self.clock.push(c.session, c.stamp);
        let mut frame = crate::util::FrameParts {
            stem: format!("kinect{}_{n:06}", self.index),
            width: FRAME_W as u32,
            height: FRAME_H as u32,
            intrinsics: self.overrides.apply(c.intrinsics),
            depth_unit_m: 0.001,
            depth: c.depth,
            meta: FrameMeta {
                frame: Some(n),
                timestamp_ns: Some(
                    (ticks as u128 * 1_000_000_000 / TICKS_PER_SECOND as u128) as u64,
                ),
                ..FrameMeta::default()
            },
            truth: None,
        }
        .into_frame();
        frame.header.capture_wall_ns = c.wall_ns;
        frame.header.capture_mono_ns = c.mono_ns;
        frame.header.device_stamp = c.stamp;
        frame.header.flags |= depthflow_contract::FLAG_DEVICE_STAMP;
        frame
    }
}

impl Source for FreenectSource {
    fn next_frame(&mut self) -> Option<Result<Frame, SourceError>> {
        let shared = self.shared.clone();
        let mut q = shared.lock();
        loop {
            if let Some(c) = q.frames.pop_front() {
                drop(q);
                // the player may be waiting for room
                shared.cond.notify_all();
                return Some(Ok(self.frame(c)));
            }
            if q.ended || depthflow_runtime::termination_requested() {
                return None;
            }
            // Short waits: SIGTERM must not wait for a device that is away.
            q = shared
                .cond
                .wait_timeout(q, Duration::from_millis(100))
                .unwrap_or_else(|p| p.into_inner())
                .0;
        }
    }
}

impl Drop for FreenectSource {
    fn drop(&mut self) {
        self.stop();
        let q = self.shared.lock();
        if q.dropped > 0 || q.reconnects > 0 {
            tracing::info!(
                "freenect:{}: {} frames delivered, {} dropped for want of room, {} reconnects",
                self.index,
                self.frames,
                q.dropped,
                q.reconnects
            );
        }
    }
}

/// The device's 32-bit clock, unwrapped into 64 bits (it wraps every 71.6 s); a new
/// connection starts a new count.
#[derive(Debug, Default)]
struct Unwrap {
    session: u32,
    last: Option<u32>,
    high: u64,
}

impl Unwrap {
    fn push(&mut self, session: u32, stamp: u32) -> u64 {
        if session != self.session {
            *self = Unwrap {
                session,
                ..Unwrap::default()
            };
        }
        if self.last.is_some_and(|l| stamp < l) {
            self.high += 1 << 32;
        }
        self.last = Some(stamp);
        self.high + stamp as u64
    }
}

/// The capture thread's loop: pump, hand frames over, reconnect when the device goes away.
fn capture<B: Backend>(
    backend: &mut B,
    first: Opened,
    shared: &Shared,
    policy: Policy,
    index: u32,
) {
    let mut opened = Some(first);
    let mut session = 0u32;
    let mut last_frame = Instant::now();
    let mut backoff = policy.backoff;
    let mut away_since: Option<Instant> = None;
    let mut last_report = Instant::now();
    let mut attempts = 0u64;
    let mut dropped_reported = 0u64;
    while !shared.stopped() {
        let Some(dev) = &opened else {
            // Away: try again after the backoff.
            if !shared.sleep(backoff) {
                break;
            }
            attempts += 1;
            match backend.open() {
                Ok(o) => {
                    let away = away_since.take().map(|t| t.elapsed()).unwrap_or_default();
                    tracing::info!(
                        "freenect:{index}: back after {:.1} s ({attempts} attempts): {}",
                        away.as_secs_f64(),
                        o.description
                    );
                    shared.lock().reconnects += 1;
                    opened = Some(o);
                    session += 1;
                    last_frame = Instant::now();
                    backoff = policy.backoff;
                    attempts = 0;
                }
                Err(e) => {
                    backoff = (backoff * 2).min(policy.backoff_max);
                    if last_report.elapsed() >= policy.report_every {
                        let away = away_since.map(|t| t.elapsed()).unwrap_or_default();
                        tracing::warn!(
                            "freenect:{index}: still away after {:.0} s ({attempts} attempts; last: {e})",
                            away.as_secs_f64()
                        );
                        last_report = Instant::now();
                    } else {
                        tracing::debug!("freenect:{index}: reopen failed: {e}");
                    }
                }
            }
            continue;
        };
        if dev.player {
            // A recording waits for room: nothing is lost.
            let mut q = shared.lock();
            while q.frames.len() >= policy.queue && !shared.stopped() {
                q = shared
                    .cond
                    .wait_timeout(q, Duration::from_millis(100))
                    .unwrap_or_else(|p| p.into_inner())
                    .0;
            }
        }
        match backend.pump() {
            Pump::Frame {
                raw,
                stamp,
                wall_ns,
                mono_ns,
            } => {
                last_frame = Instant::now();
                let c = Captured {
                    depth: dev.table.convert(&raw),
                    stamp,
                    wall_ns,
                    mono_ns,
                    intrinsics: dev.intrinsics,
                    session,
                };
                let mut q = shared.lock();
                if q.frames.len() >= policy.queue {
                    q.frames.pop_front();
                    q.dropped += 1;
                }
                q.frames.push_back(c);
                let dropped = q.dropped;
                drop(q);
                shared.cond.notify_all();
                if dropped > dropped_reported && last_report.elapsed() >= policy.report_every {
                    tracing::warn!(
                        "freenect:{index}: {} frames dropped (ingest did not take them in time), {dropped} in all",
                        dropped - dropped_reported
                    );
                    dropped_reported = dropped;
                    last_report = Instant::now();
                }
            }
            Pump::Idle => {
                if !dev.player && last_frame.elapsed() >= policy.stall {
                    lost(
                        backend,
                        &mut opened,
                        &mut away_since,
                        index,
                        &format!(
                            "no depth frame for {:.1} s",
                            last_frame.elapsed().as_secs_f64()
                        ),
                    );
                    last_report = Instant::now();
                }
            }
            Pump::Lost(reason) => {
                if dev.player {
                    tracing::warn!(
                        "freenect:{index}: the player failed ({reason}); ending the stream"
                    );
                    break;
                }
                lost(backend, &mut opened, &mut away_since, index, &reason);
                last_report = Instant::now();
            }
            Pump::End => {
                tracing::info!("freenect:{index}: end of the recording");
                break;
            }
        }
    }
}

fn lost<B: Backend>(
    backend: &mut B,
    opened: &mut Option<Opened>,
    away_since: &mut Option<Instant>,
    index: u32,
    reason: &str,
) {
    tracing::warn!("freenect:{index}: the Kinect went away ({reason}); reconnecting");
    backend.close();
    *opened = None;
    *away_since = Some(Instant::now());
}

impl Overrides {
    fn apply(&self, k: Intrinsics) -> Intrinsics {
        Intrinsics {
            fx: self.fx.unwrap_or(k.fx),
            fy: self.fy.unwrap_or(k.fy),
            cx: self.cx.unwrap_or(k.cx),
            cy: self.cy.unwrap_or(k.cy),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One step of a scripted device.
    #[derive(Debug, Clone)]
    enum Step {
        /// `open` succeeds / fails.
        Open,
        OpenFails,
        /// `pump` gives a frame of this disparity with this device stamp.
        Frame(u16, u32),
        Idle,
        Lost,
        End,
    }

    struct Script {
        steps: Arc<Mutex<VecDeque<Step>>>,
        log: Arc<Mutex<Vec<String>>>,
        player: bool,
    }

    impl Backend for Script {
        fn open(&mut self) -> Result<Opened, String> {
            let step = self.steps.lock().unwrap().pop_front();
            self.log.lock().unwrap().push(format!("open {step:?}"));
            match step {
                Some(Step::Open) => Ok(Opened {
                    table: DepthTable::nominal(),
                    intrinsics: super::super::zero_plane_intrinsics(120.0, 0.1042),
                    player: self.player,
                    description: "scripted".into(),
                }),
                _ => Err("no device".into()),
            }
        }
        fn pump(&mut self) -> Pump {
            let mut steps = self.steps.lock().unwrap();
            // the next open's step waits for the loop to reopen
            let step = match steps.front() {
                Some(Step::Open | Step::OpenFails) => None,
                _ => steps.pop_front(),
            };
            drop(steps);
            match step {
                Some(Step::Frame(d, stamp)) => Pump::Frame {
                    raw: vec![d; FRAME_W * FRAME_H],
                    stamp,
                    wall_ns: 1,
                    mono_ns: stamp as u64,
                },
                Some(Step::Lost) => Pump::Lost("scripted loss".into()),
                Some(Step::End) => Pump::End,
                // A script that ran out idles (the source is stopped by the test).
                _ => {
                    std::thread::sleep(Duration::from_millis(1));
                    Pump::Idle
                }
            }
        }
        fn close(&mut self) {
            self.log.lock().unwrap().push("close".into());
        }
    }

    fn fast() -> Policy {
        Policy {
            queue: 2,
            stall: Duration::from_millis(50),
            backoff: Duration::from_millis(1),
            backoff_max: Duration::from_millis(4),
            report_every: Duration::from_secs(60),
        }
    }

    fn start(
        steps: Vec<Step>,
        player: bool,
        policy: Policy,
        overrides: Overrides,
    ) -> (Result<FreenectSource, String>, Arc<Mutex<Vec<String>>>) {
        let log = Arc::new(Mutex::new(Vec::new()));
        let script = Script {
            steps: Arc::new(Mutex::new(steps.into())),
            log: log.clone(),
            player,
        };
        (
            FreenectSource::start(move || script, 0, overrides, policy),
            log,
        )
    }

    #[test]
    fn no_device_at_start_is_an_error() {
        let (r, log) = start(vec![Step::OpenFails], false, fast(), Overrides::default());
        assert_eq!(r.err().as_deref(), Some("no device"));
        assert_eq!(log.lock().unwrap().len(), 1);
    }

    #[test]
    fn a_lost_device_is_reopened_with_backoff_and_the_stream_goes_on() {
        use Step::*;
        let steps = vec![
            Open,
            Frame(600, 10),
            Frame(700, 2_000_010),
            Lost,
            OpenFails,
            OpenFails,
            OpenFails,
            Open,
            Frame(1000, 5),
        ];
        let (src, log) = start(steps, false, fast(), Overrides::default());
        let mut src = src.unwrap();
        let mut got = vec![];
        for _ in 0..3 {
            let f = src.next_frame().unwrap().unwrap();
            got.push((
                f.depth[0],
                f.header.device_stamp,
                f.meta.timestamp_ns.unwrap(),
            ));
            assert_eq!(f.header.flags & depthflow_contract::FLAG_DEVICE_STAMP, 2);
            assert_eq!((f.header.width, f.header.height), (640, 480));
            assert_eq!(f.depth.len(), FRAME_W * FRAME_H);
            assert_eq!(f.header.capture_mono_ns, f.header.device_stamp as u64);
        }
        // NYU's model: 600 -> 713 mm, 700 -> 895 mm, 1000 -> 3798 mm; the clock restarts
        // with the new connection
        assert_eq!(
            got,
            vec![(713, 10, 166), (895, 2_000_010, 33_333_500), (3798, 5, 83)]
        );
        drop(src);
        let log = log.lock().unwrap().clone();
        // the script's five opens, in order (a loaded host may stall once more after the
        // last frame: later opens find the script empty)
        let opens = log.iter().filter(|l| l.starts_with("open Some")).count();
        assert_eq!(opens, 5, "{log:?}");
        // closed when lost, and at the end (a failed open cleans up after itself)
        assert_eq!(log[..2], ["open Some(Open)", "close"], "{log:?}");
        assert!(log.iter().filter(|l| *l == "close").count() >= 2, "{log:?}");
    }

    #[test]
    fn a_silent_device_counts_as_lost() {
        use Step::*;
        let policy = Policy {
            stall: Duration::from_millis(20),
            ..fast()
        };
        let steps = vec![Open, Frame(600, 1), Idle, Idle, Open, Frame(650, 7)];
        let (src, log) = start(steps, false, policy, Overrides::default());
        let mut src = src.unwrap();
        assert_eq!(src.next_frame().unwrap().unwrap().header.device_stamp, 1);
        // nothing comes for 20 ms: closed, reopened, and the next frame arrives
        assert_eq!(src.next_frame().unwrap().unwrap().header.device_stamp, 7);
        assert!(src.shared.lock().reconnects >= 1);
        drop(src);
        let log = log.lock().unwrap().clone();
        assert_eq!(
            log[..3],
            ["open Some(Open)", "close", "open Some(Open)"],
            "{log:?}"
        );
        assert_eq!(log.last().map(String::as_str), Some("close"), "{log:?}");
    }

    #[test]
    fn a_player_waits_for_the_reader_and_ends_the_stream() {
        use Step::*;
        let mut steps = vec![Open];
        steps.extend((0..20u32).map(|i| Frame(500 + i as u16, i * 2_000_000)));
        steps.push(End);
        let (src, _) = start(steps, true, fast(), Overrides::default());
        let mut src = src.unwrap();
        let mut stamps = vec![];
        while let Some(f) = src.next_frame() {
            // a slow reader: the player must not drop anything
            std::thread::sleep(Duration::from_millis(2));
            let f = f.unwrap();
            assert_eq!(f.header.stem(), format!("kinect0_{:06}", stamps.len()));
            stamps.push(f.header.device_stamp);
        }
        assert_eq!(stamps, (0..20).map(|i| i * 2_000_000).collect::<Vec<_>>());
        assert_eq!(src.shared.lock().dropped, 0);
    }

    #[test]
    fn a_device_drops_the_oldest_frames_for_a_slow_reader() {
        use Step::*;
        let mut steps = vec![Open];
        steps.extend((0..10u32).map(|i| Frame(600, i)));
        let (src, _) = start(steps, false, fast(), Overrides::default());
        let mut src = src.unwrap();
        // let the device run ahead: only the newest two are kept
        let t = Instant::now();
        while src.shared.lock().dropped < 8 && t.elapsed() < Duration::from_secs(10) {
            std::thread::sleep(Duration::from_millis(5));
        }
        let a = src.next_frame().unwrap().unwrap().header.device_stamp;
        let b = src.next_frame().unwrap().unwrap().header.device_stamp;
        assert_eq!((a, b), (8, 9));
        assert_eq!(src.shared.lock().dropped, 8);
    }

    #[test]
    fn intrinsics_overrides_replace_the_devices() {
        use Step::*;
        let o = Overrides {
            fx: Some(580.0),
            cy: Some(244.5),
            ..Overrides::default()
        };
        let (src, _) = start(vec![Open, Frame(600, 1)], false, fast(), o);
        let f = src.unwrap().next_frame().unwrap().unwrap();
        let h = f.header;
        assert_eq!((h.fx, h.cx, h.cy), (580.0, 320.0, 244.5));
        assert!((h.fy - 575.816).abs() < 1e-3, "{}", h.fy);
    }

    #[test]
    fn the_device_clock_is_unwrapped() {
        let mut u = Unwrap::default();
        assert_eq!(u.push(0, u32::MAX - 5), u32::MAX as u64 - 5);
        assert_eq!(u.push(0, 3), (1u64 << 32) + 3);
        assert_eq!(u.push(0, 10), (1u64 << 32) + 10);
        // a new connection counts afresh
        assert_eq!(u.push(1, 7), 7);
    }
}
