//! `depthflow bench transport`: one hop through iceoryx2 against a Unix socket copy.
//!
//! Both transports move the same u16 depth frame (640x480, 1920x1080, 3840x2160) from the
//! sender's own memory to a point where the receiver can read it:
//! * **iceoryx2**: the sender stamps `mono_ns()`, loans a slice, copies the frame into it
//!   (what a stage producing its output in place would write anyway), sends and notifies;
//!   the receiver, woken by its listener, receives, reads the first and last element and
//!   stamps `mono_ns()` again. Nothing else is copied.
//! * **Unix socket** (`std::os::unix::net`): the sender stamps, writes a 16-byte header
//!   (stamp, length) and the whole frame; the receiver reads it all into its own buffer,
//!   reads the first and last element and stamps.
//!
//! Reported latency is **one way** (receiver stamp − sender stamp, `CLOCK_MONOTONIC`). After
//! each hop the receiver replies (an 8-byte iceoryx2 sample plus notification, or one byte on
//! the socket) and only then the next frame goes: ping-pong, so no hop queues behind another.
//! Throughput is frame bytes × hops / wall time of the ping-pong loop (it includes the
//! replies, so it is a lower bound on what a one-way stream would reach).
//!
//! The peer is a **thread** of this process with its own iceoryx2 node and ports, not a
//! second process: `main.rs` belongs to the lead and has no hidden peer sub-command, and
//! fork() in a multi-threaded process is unsafe. Shared memory and the socket behave the
//! same across threads as across processes (the kernel copies, context switches and wake-ups
//! are identical); what a thread peer saves is only the page-table difference of a separate
//! address space, which iceoryx2 pays once when it maps the segment (covered by warm-up).

use anyhow::{Context, anyhow, bail};
use depthflow_runtime::mono_ns;
use iceoryx2::prelude::*;
use std::io::{Read, Write};
use std::os::unix::net::UnixStream;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

type Ipc = ipc::Service;

/// One frame size, both transports side by side. Latencies are one way, microseconds.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TransportRow {
    pub megapixels: f64,
    pub width: u32,
    pub height: u32,
    pub iceoryx2_p50_us: f64,
    pub iceoryx2_p99_us: f64,
    pub socket_p50_us: f64,
    pub socket_p99_us: f64,
    /// Timed hops per transport (after [`WARMUP`] untimed ones).
    pub iterations: usize,
    pub frame_bytes: usize,
    /// Frame bytes moved per second of ping-pong wall time, GB/s (10^9 bytes).
    pub iceoryx2_gb_per_s: f64,
    pub socket_gb_per_s: f64,
}

/// Frame sizes and their hop counts at scale 1 (fewer for the big frames: each socket hop
/// of 16.6 MB costs milliseconds).
const SIZES: [(u32, u32, usize); 3] = [(640, 480, 200), (1920, 1080, 100), (3840, 2160, 40)];
/// Untimed hops first: they fault in the shared memory pages and the socket buffers.
const WARMUP: usize = 3;
/// A hop that takes longer than this means the peer is gone.
const TIMEOUT: Duration = Duration::from_secs(10);
/// Longest single event wait; the waits repeat, re-checking the subscriber, until
/// [`TIMEOUT`]. One wait of the whole timeout sometimes slept through a notification
/// (about 1 run in 20 of the unit test stopped after its third reply, which had been
/// delivered; with 100 ms waits, none in 100 runs, and no reply took 90 ms).
const WAIT_SLICE: Duration = Duration::from_millis(100);

/// Separates the services of successive runs in one process.
static RUN: AtomicU64 = AtomicU64::new(0);

/// Runs every size; `iterations_scale` multiplies the hop counts (at least 1 each).
pub fn bench_transport(iterations_scale: f64) -> anyhow::Result<Vec<TransportRow>> {
    let scale = if iterations_scale.is_finite() && iterations_scale > 0.0 {
        iterations_scale
    } else {
        1.0
    };
    let plan: Vec<(u32, u32, usize)> = SIZES
        .iter()
        .map(|&(w, h, n)| (w, h, ((n as f64 * scale).round() as usize).max(1)))
        .collect();
    bench_sizes(&plan)
}

fn bench_sizes(plan: &[(u32, u32, usize)]) -> anyhow::Result<Vec<TransportRow>> {
    let mut rows = Vec::with_capacity(plan.len());
    for &(width, height, n) in plan {
        let len = width as usize * height as usize;
        // A non-constant pattern, so nothing can treat the frame as zeros.
        let frame: Vec<u16> = (0..len).map(|i| (i as u16).wrapping_mul(31)).collect();
        let ice =
            iceoryx2_hops(&frame, n).with_context(|| format!("iceoryx2 hop, {width}x{height}"))?;
        let sock =
            socket_hops(&frame, n).with_context(|| format!("unix socket hop, {width}x{height}"))?;
        let bytes = len * std::mem::size_of::<u16>();
        rows.push(TransportRow {
            megapixels: len as f64 / 1e6,
            width,
            height,
            iceoryx2_p50_us: percentile_us(&ice.one_way_ns, 0.50),
            iceoryx2_p99_us: percentile_us(&ice.one_way_ns, 0.99),
            socket_p50_us: percentile_us(&sock.one_way_ns, 0.50),
            socket_p99_us: percentile_us(&sock.one_way_ns, 0.99),
            iterations: n,
            frame_bytes: bytes,
            iceoryx2_gb_per_s: gb_per_s(bytes, n, ice.elapsed),
            socket_gb_per_s: gb_per_s(bytes, n, sock.elapsed),
        });
    }
    Ok(rows)
}

pub fn print_transport(rows: &[TransportRow]) {
    println!(
        "transport: one hop of a u16 depth frame, sender's memory -> readable by the receiver"
    );
    println!(
        "latency is ONE-WAY (CLOCK_MONOTONIC, sender stamp -> receiver stamp), ping-pong, {WARMUP} warm-up hops;"
    );
    println!(
        "the peer is a thread with its own iceoryx2 node; GB/s = frame bytes x hops / ping-pong wall time"
    );
    println!(
        "{:<20} {:>7} {:>5} | {:>12} {:>10} {:>7} | {:>12} {:>10} {:>7} | {:>9}",
        "frame",
        "MB",
        "hops",
        "iceoryx2 p50",
        "p99",
        "GB/s",
        "socket p50",
        "p99",
        "GB/s",
        "p50 ratio"
    );
    for r in rows {
        let ratio = if r.iceoryx2_p50_us > 0.0 {
            r.socket_p50_us / r.iceoryx2_p50_us
        } else {
            f64::NAN
        };
        println!(
            "{:<20} {:>7.2} {:>5} | {:>9.1} us {:>7.1} us {:>7.2} | {:>9.1} us {:>7.1} us {:>7.2} | {:>8.1}x",
            format!("{}x{} ({:.1} MP)", r.width, r.height, r.megapixels),
            r.frame_bytes as f64 / 1e6,
            r.iterations,
            r.iceoryx2_p50_us,
            r.iceoryx2_p99_us,
            r.iceoryx2_gb_per_s,
            r.socket_p50_us,
            r.socket_p99_us,
            r.socket_gb_per_s,
            ratio
        );
    }
}

/// Nearest-rank percentile, microseconds (0 for no samples).
fn percentile_us(ns: &[u64], p: f64) -> f64 {
    if ns.is_empty() {
        return 0.0;
    }
    let mut v = ns.to_vec();
    v.sort_unstable();
    let rank = ((p * v.len() as f64).ceil() as usize).clamp(1, v.len());
    v[rank - 1] as f64 / 1e3
}

fn gb_per_s(bytes: usize, hops: usize, elapsed: Duration) -> f64 {
    let s = elapsed.as_secs_f64();
    if s > 0.0 {
        (bytes * hops) as f64 / s / 1e9
    } else {
        0.0
    }
}

struct Hops {
    /// Timed hops only.
    one_way_ns: Vec<u64>,
    /// Wall time of the timed ping-pong loop.
    elapsed: Duration,
}

fn service_name(s: &str) -> anyhow::Result<ServiceName> {
    s.try_into()
        .map_err(|e| anyhow!("service name `{s}`: {e:?}"))
}

fn node() -> anyhow::Result<Node<Ipc>> {
    NodeBuilder::new()
        .create::<Ipc>()
        .map_err(|e| anyhow!("create node: {e:?}"))
}

/// Names of the frame and reply services of one run (unique per process and run).
fn run_names() -> (String, String) {
    let base = format!(
        "depthflow-bench-transport/{}/{}",
        std::process::id(),
        RUN.fetch_add(1, Ordering::Relaxed)
    );
    (format!("{base}/frame"), format!("{base}/reply"))
}

fn iceoryx2_hops(frame: &[u16], n: usize) -> anyhow::Result<Hops> {
    let (frame_name, reply_name) = run_names();
    let node = node()?;
    let frame_svc = service_name(&frame_name)?;
    let reply_svc = service_name(&reply_name)?;
    // One publisher, one subscriber, one sample in flight: a few frames of shared memory
    // instead of the default sizing (8 subscribers x 2 buffered), which would be ~0.5 GB
    // at 8 MP.
    let frames = node
        .service_builder(&frame_svc)
        .publish_subscribe::<[u16]>()
        .user_header::<u64>()
        .enable_safe_overflow(false)
        .history_size(0)
        .subscriber_max_buffer_size(1)
        .subscriber_max_borrowed_samples(1)
        .max_publishers(1)
        .max_subscribers(1)
        .create()
        .map_err(|e| anyhow!("create {frame_name}: {e:?}"))?;
    let frame_event = node
        .service_builder(&frame_svc)
        .event()
        .max_notifiers(1)
        .max_listeners(1)
        .create()
        .map_err(|e| anyhow!("create event {frame_name}: {e:?}"))?;
    let replies = node
        .service_builder(&reply_svc)
        .publish_subscribe::<u64>()
        .enable_safe_overflow(false)
        .history_size(0)
        .subscriber_max_buffer_size(1)
        .subscriber_max_borrowed_samples(1)
        .max_publishers(1)
        .max_subscribers(1)
        .create()
        .map_err(|e| anyhow!("create {reply_name}: {e:?}"))?;
    let reply_event = node
        .service_builder(&reply_svc)
        .event()
        .max_notifiers(1)
        .max_listeners(1)
        .create()
        .map_err(|e| anyhow!("create event {reply_name}: {e:?}"))?;
    let publisher = frames
        .publisher_builder()
        .initial_max_slice_len(frame.len().max(1))
        .max_loaned_samples(1)
        .create()
        .map_err(|e| anyhow!("create publisher: {e:?}"))?;
    let notifier = frame_event
        .notifier_builder()
        .create()
        .map_err(|e| anyhow!("create notifier: {e:?}"))?;
    let reply_sub = replies
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow!("create reply subscriber: {e:?}"))?;
    let reply_listener = reply_event
        .listener_builder()
        .create()
        .map_err(|e| anyhow!("create reply listener: {e:?}"))?;

    let total = WARMUP + n;
    let len = frame.len();
    let (ready_tx, ready_rx) = mpsc::channel::<()>();
    let peer =
        std::thread::spawn(move || iceoryx2_peer(&frame_name, &reply_name, len, total, ready_tx));
    let driven = ready_rx
        .recv_timeout(TIMEOUT)
        .map_err(|_| anyhow!("peer did not start"))
        .and_then(|()| {
            let mut start = Instant::now();
            for i in 0..total {
                if i == WARMUP {
                    start = Instant::now();
                }
                let t0 = mono_ns();
                let sample = publisher
                    .loan_slice_uninit(len)
                    .map_err(|e| anyhow!("loan {len} elements: {e:?}"))?;
                let mut sample = sample.write_from_slice(frame);
                *sample.user_header_mut() = t0;
                sample.send().map_err(|e| anyhow!("send: {e:?}"))?;
                notifier.notify().map_err(|e| anyhow!("notify: {e:?}"))?;
                let waiting = Instant::now();
                loop {
                    match reply_sub.receive() {
                        Ok(Some(_)) => break,
                        Ok(None) => {}
                        Err(e) => bail!("receive reply: {e:?}"),
                    }
                    if waiting.elapsed() > TIMEOUT {
                        bail!("no reply within {TIMEOUT:?}");
                    }
                    reply_listener
                        .timed_wait(|_| {}, WAIT_SLICE)
                        .map_err(|e| anyhow!("wait for reply: {e:?}"))?;
                }
            }
            Ok(start.elapsed())
        });
    // The peer's error explains a timeout here, so it goes first.
    let one_way = peer
        .join()
        .map_err(|_| anyhow!("iceoryx2 peer thread panicked"))??;
    let elapsed = driven?;
    Ok(Hops {
        one_way_ns: one_way.get(WARMUP..).unwrap_or_default().to_vec(),
        elapsed,
    })
}

/// The receiving side: its own node and ports on the services the sender created.
fn iceoryx2_peer(
    frame_name: &str,
    reply_name: &str,
    len: usize,
    total: usize,
    ready: mpsc::Sender<()>,
) -> anyhow::Result<Vec<u64>> {
    let node = node()?;
    let frames = node
        .service_builder(&service_name(frame_name)?)
        .publish_subscribe::<[u16]>()
        .user_header::<u64>()
        .open()
        .map_err(|e| anyhow!("open {frame_name}: {e:?}"))?;
    let frame_event = node
        .service_builder(&service_name(frame_name)?)
        .event()
        .open()
        .map_err(|e| anyhow!("open event {frame_name}: {e:?}"))?;
    let replies = node
        .service_builder(&service_name(reply_name)?)
        .publish_subscribe::<u64>()
        .open()
        .map_err(|e| anyhow!("open {reply_name}: {e:?}"))?;
    let reply_event = node
        .service_builder(&service_name(reply_name)?)
        .event()
        .open()
        .map_err(|e| anyhow!("open event {reply_name}: {e:?}"))?;
    let subscriber = frames
        .subscriber_builder()
        .buffer_size(1)
        .create()
        .map_err(|e| anyhow!("create subscriber: {e:?}"))?;
    let listener = frame_event
        .listener_builder()
        .create()
        .map_err(|e| anyhow!("create listener: {e:?}"))?;
    let reply_pub = replies
        .publisher_builder()
        .create()
        .map_err(|e| anyhow!("create reply publisher: {e:?}"))?;
    let reply_notifier = reply_event
        .notifier_builder()
        .create()
        .map_err(|e| anyhow!("create reply notifier: {e:?}"))?;
    ready.send(()).map_err(|_| anyhow!("sender gone"))?;

    let mut one_way = Vec::with_capacity(total);
    let mut waiting = Instant::now();
    while one_way.len() < total {
        match subscriber.receive() {
            Ok(Some(sample)) => {
                let sent = *sample.user_header();
                let p = sample.payload();
                if p.len() != len {
                    bail!("frame of {} elements, expected {len}", p.len());
                }
                // Touch both ends: the data is really readable here.
                let touch = p.first().copied().unwrap_or(0) ^ p.last().copied().unwrap_or(0);
                std::hint::black_box(touch);
                let t1 = mono_ns();
                drop(sample);
                one_way.push(t1.saturating_sub(sent));
                waiting = Instant::now();
                reply_pub
                    .send_copy(t1)
                    .map_err(|e| anyhow!("send reply: {e:?}"))?;
                reply_notifier
                    .notify()
                    .map_err(|e| anyhow!("notify reply: {e:?}"))?;
            }
            Ok(None) => {
                if waiting.elapsed() > TIMEOUT {
                    bail!(
                        "no frame within {TIMEOUT:?} (after {} of {total})",
                        one_way.len()
                    );
                }
                listener
                    .timed_wait(|_| {}, WAIT_SLICE)
                    .map_err(|e| anyhow!("wait for frame: {e:?}"))?;
            }
            Err(e) => bail!("receive frame: {e:?}"),
        }
    }
    Ok(one_way)
}

fn socket_hops(frame: &[u16], n: usize) -> anyhow::Result<Hops> {
    let bytes: Vec<u8> = frame.iter().flat_map(|v| v.to_le_bytes()).collect();
    let (mut tx, mut rx) = UnixStream::pair().context("socket pair")?;
    tx.set_read_timeout(Some(TIMEOUT))?;
    rx.set_read_timeout(Some(TIMEOUT))?;
    let total = WARMUP + n;
    let len = bytes.len();
    let peer = std::thread::spawn(move || -> anyhow::Result<Vec<u64>> {
        let mut buf = vec![0u8; len];
        let mut one_way = Vec::with_capacity(total);
        for _ in 0..total {
            let mut head = [0u8; 16];
            rx.read_exact(&mut head).context("read header")?;
            let sent = u64::from_le_bytes(head[..8].try_into()?);
            let n = u64::from_le_bytes(head[8..].try_into()?) as usize;
            if n != len {
                bail!("frame of {n} bytes, expected {len}");
            }
            rx.read_exact(&mut buf).context("read frame")?;
            let first = buf.get(..2).map_or(0, |b| u16::from_le_bytes([b[0], b[1]]));
            let last = buf
                .get(len.saturating_sub(2)..)
                .map_or(0, |b| u16::from_le_bytes([b[0], b[1]]));
            std::hint::black_box(first ^ last);
            let t1 = mono_ns();
            one_way.push(t1.saturating_sub(sent));
            rx.write_all(&[1]).context("write reply")?;
        }
        Ok(one_way)
    });
    let driven = socket_drive(&mut tx, &bytes, total);
    // Unblocks a peer still reading if the sender failed.
    drop(tx);
    let one_way = peer
        .join()
        .map_err(|_| anyhow!("socket peer thread panicked"))??;
    let elapsed = driven?;
    Ok(Hops {
        one_way_ns: one_way.get(WARMUP..).unwrap_or_default().to_vec(),
        elapsed,
    })
}

/// The sending side of the socket ping-pong; returns the wall time of the timed hops.
fn socket_drive(tx: &mut UnixStream, bytes: &[u8], total: usize) -> anyhow::Result<Duration> {
    let mut start = Instant::now();
    for i in 0..total {
        if i == WARMUP {
            start = Instant::now();
        }
        let t0 = mono_ns();
        let mut head = [0u8; 16];
        head[..8].copy_from_slice(&t0.to_le_bytes());
        head[8..].copy_from_slice(&(bytes.len() as u64).to_le_bytes());
        tx.write_all(&head).context("write header")?;
        tx.write_all(bytes).context("write frame")?;
        let mut reply = [0u8; 1];
        tx.read_exact(&mut reply).context("read reply")?;
    }
    Ok(start.elapsed())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentile_is_nearest_rank() {
        let v: Vec<u64> = (1..=100).map(|i| i * 1000).collect();
        assert_eq!(percentile_us(&v, 0.50), 50.0);
        assert_eq!(percentile_us(&v, 0.99), 99.0);
        assert_eq!(percentile_us(&[7000], 0.99), 7.0);
        assert_eq!(percentile_us(&[], 0.5), 0.0);
    }

    #[test]
    fn tiny_run_gives_finite_positive_numbers() {
        let rows = bench_sizes(&[(640, 480, 2)]).unwrap();
        assert_eq!(rows.len(), 1);
        let r = &rows[0];
        println!("{r:?}");
        assert_eq!((r.width, r.height, r.iterations), (640, 480, 2));
        assert_eq!(r.frame_bytes, 640 * 480 * 2);
        for v in [
            r.megapixels,
            r.iceoryx2_p50_us,
            r.iceoryx2_p99_us,
            r.socket_p50_us,
            r.socket_p99_us,
            r.iceoryx2_gb_per_s,
            r.socket_gb_per_s,
        ] {
            assert!(v.is_finite() && v > 0.0, "{r:?}");
        }
        assert!(r.iceoryx2_p99_us >= r.iceoryx2_p50_us);
        assert!(r.socket_p99_us >= r.socket_p50_us);
        print_transport(&rows);
    }
}
