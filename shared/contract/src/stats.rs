use crate::{ContractError, FORMAT_VERSION, STAGE_NAME_LEN, read_fixed_str, write_fixed_str};
use iceoryx2::prelude::*;

/// Upper bounds (ms) of the latency histogram buckets carried in [`StageStats`]; the last
/// bucket is everything above. Prometheus histograms are built from these.
pub const LATENCY_BUCKETS_MS: [f64; 15] = [
    0.1, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 33.0, 50.0, 100.0, 250.0, 500.0, 1000.0, 5000.0,
];
pub const LATENCY_BUCKET_COUNT: usize = LATENCY_BUCKETS_MS.len() + 1;

/// Percentiles of one latency distribution, nanoseconds, over the stage's whole run.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable,
)]
#[repr(C)]
#[type_name("depthflow::LatencySummary")]
pub struct LatencySummary {
    pub count: u64,
    pub p50_ns: u64,
    pub p90_ns: u64,
    pub p99_ns: u64,
    pub max_ns: u64,
    pub sum_ns: u64,
    /// Non-cumulative counts per [`LATENCY_BUCKETS_MS`] bucket.
    pub buckets: [u64; LATENCY_BUCKET_COUNT],
}

/// Lifecycle state of a stage replica.
pub const STATE_READY: u32 = 1;
pub const STATE_RUNNING: u32 = 2;
/// A finite source was exhausted (ingest only): `frames_out` is final.
pub const STATE_FINISHED: u32 = 3;
/// Shutting down (last stats sample of the process).
pub const STATE_STOPPED: u32 = 4;
/// Running, and waiting on a lossless output: for room in a consumer's queue (backpressure)
/// or for a consumer that went away (killed, restarting) to come back. Published while it
/// waits, so that a stage held up by another is not taken for a hung one.
pub const STATE_BLOCKED: u32 = 5;

/// What each stage replica publishes on the stats service once a second (and on ready/exit).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
#[type_name("depthflow::StageStats")]
pub struct StageStats {
    pub version: u32,
    pub stage: u16,
    pub replica: u16,
    pub replicas: u32,
    pub pid: u32,
    pub state: u32,
    pub reserved: u32,
    pub name: [u8; STAGE_NAME_LEN],
    /// Publication time, `CLOCK_MONOTONIC` ns.
    pub mono_ns: u64,
    pub uptime_ns: u64,
    pub frames_in: u64,
    pub frames_out: u64,
    /// Frames lost before this stage (sequence gaps on a `latest` edge).
    pub dropped: u64,
    /// Frames received but not processed (failed validation or processing).
    pub rejected: u64,
    /// Frames of other replicas skipped by this one.
    pub skipped: u64,
    /// Processing time: received → sent.
    pub processing: LatencySummary,
    /// Queueing time: upstream sent → received here.
    pub queueing: LatencySummary,
    /// End to end up to this stage's output: capture → sent.
    pub end_to_end: LatencySummary,
    /// User + system CPU time of the process, ns.
    pub cpu_ns: u64,
    /// Resident set size, bytes.
    pub rss_bytes: u64,
    /// Items this stage sent on: object segments (segment), described segments
    /// (descriptor), embedded ones (reduce), named detections (classify).
    pub objects_out: u64,
    /// Items this stage set aside: segments marked structure (segment), detections called
    /// unknown (classify).
    pub objects_set_aside: u64,
}

impl Default for StageStats {
    fn default() -> Self {
        Self {
            version: FORMAT_VERSION,
            stage: 0,
            replica: 0,
            replicas: 1,
            pid: 0,
            state: 0,
            reserved: 0,
            name: [0; STAGE_NAME_LEN],
            mono_ns: 0,
            uptime_ns: 0,
            frames_in: 0,
            frames_out: 0,
            dropped: 0,
            rejected: 0,
            skipped: 0,
            processing: LatencySummary::default(),
            queueing: LatencySummary::default(),
            end_to_end: LatencySummary::default(),
            cpu_ns: 0,
            rss_bytes: 0,
            objects_out: 0,
            objects_set_aside: 0,
        }
    }
}

impl StageStats {
    pub fn name(&self) -> String {
        read_fixed_str(&self.name)
    }
    pub fn set_name(&mut self, name: &str) {
        write_fixed_str(&mut self.name, name);
    }
    pub fn validate(&self) -> Result<(), ContractError> {
        if self.version != FORMAT_VERSION {
            return Err(ContractError::Version {
                found: self.version,
                expected: FORMAT_VERSION,
            });
        }
        if self.replicas == 0 || self.replica as u32 >= self.replicas {
            return Err(ContractError::Stats(format!(
                "replica {} of {}",
                self.replica, self.replicas
            )));
        }
        Ok(())
    }
}
