use crate::StageProcess;
use anyhow::anyhow;
use std::time::{Duration, Instant};

/// Paces a source: as fast as downstream takes (`max`, the default; a lossless edge then
/// throttles through backpressure), at a fixed rate, or by the recording's own time stamps.
#[derive(Debug)]
pub struct Pacer {
    period: Option<Duration>,
    realtime: bool,
    start: Option<Instant>,
    first_ts: Option<u64>,
    count: u64,
}

impl Pacer {
    pub fn new(rate: Option<&str>, realtime: bool) -> anyhow::Result<Pacer> {
        let period = match rate {
            None | Some("max") => None,
            Some(r) => {
                let hz: f64 = r
                    .parse()
                    .map_err(|_| anyhow!("--rate `{r}`: expected `max` or frames per second"))?;
                if !(hz.is_finite() && hz > 0.0) {
                    return Err(anyhow!("--rate {hz}: must be positive"));
                }
                Some(Duration::from_secs_f64(1.0 / hz))
            }
        };
        Ok(Pacer {
            period,
            realtime,
            start: None,
            first_ts: None,
            count: 0,
        })
    }

    /// Starts the timeline again (a looped source begins a new pass).
    pub fn restart(&mut self) {
        self.start = None;
        self.first_ts = None;
        self.count = 0;
    }

    /// Sleeps until the next frame is due; false if SIGINT/SIGTERM or the end of the stream
    /// came meanwhile.
    pub fn wait(&mut self, stage: &mut StageProcess, timestamp_ns: Option<u64>) -> bool {
        let start = *self.start.get_or_insert_with(Instant::now);
        let due = if self.realtime {
            match timestamp_ns {
                Some(ts) => {
                    let first = *self.first_ts.get_or_insert(ts);
                    Some(start + Duration::from_nanos(ts.saturating_sub(first)))
                }
                None => self.period.map(|p| start + p * self.count as u32),
            }
        } else {
            self.period.map(|p| start + p.mul_f64(self.count as f64))
        };
        self.count += 1;
        match due {
            Some(t) => {
                let now = Instant::now();
                t <= now || stage.sleep(t - now)
            }
            None => true,
        }
    }
}
