//! `depthflow up`: starts every stage of a manifest as its own process, waits until all are
//! ready, supervises them, watches the last edge, and stops everything cleanly.

use crate::outputs::{self, SinkEvent};
use crate::summary::{LatencyMs, StageSummary, Summary};
use anyhow::{Context, anyhow, bail};
use depthflow_contract::{
    Edge, Qos, STATE_FINISHED, STATE_RUNNING, STATE_STOPPED, StageId, StageStats,
};
use depthflow_runtime::manifest::{Manifest, RestartMode};
use depthflow_runtime::{LatencyHistogram, mono_ns, open_stats_subscriber, termination_requested};
use std::collections::BTreeMap;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

/// Everything `up` (and `demo`, `bench`) can be asked to do.
#[derive(Debug, Clone, Default)]
pub struct UpOptions {
    pub source: Option<String>,
    pub until: Option<StageId>,
    pub frames: Option<u64>,
    pub qos: Option<Qos>,
    pub out: Option<PathBuf>,
    pub summary_json: Option<PathBuf>,
    pub looping: bool,
    /// `max` or frames per second.
    pub rate: Option<String>,
    pub realtime: bool,
    pub depth_scale: Option<f64>,
    pub prefix: Option<String>,
    /// Print each frame's detections (demo).
    pub print_detections: bool,
    /// Add CPU % and RSS per stage to the summary (bench).
    pub with_resources: bool,
    /// Model file for descriptor, reduce, classify (overrides the manifest's).
    pub model: Option<PathBuf>,
    /// Prometheus exposition address.
    pub metrics: Option<std::net::SocketAddr>,
    /// Time to wait for a stage to become ready.
    pub ready_timeout: Option<Duration>,
    /// Start the ROS 2 bridge node (`--ros2`; also when the manifest's `[ros2]` has
    /// `enabled = true`).
    pub ros2: bool,
}

struct Proc {
    stage: StageId,
    /// The stage's name, or the node's (`ros2`).
    name: String,
    /// A node beside the frame line (the ROS 2 bridge): its counts are not the graph's.
    side: bool,
    replica: u16,
    replicas: u16,
    args: Vec<String>,
    program: Vec<String>,
    child: Option<Child>,
    pid: u32,
    restarts: u32,
    restart_at: Option<Instant>,
    backoff: Duration,
}

impl Proc {
    fn spawn(&mut self) -> anyhow::Result<()> {
        let (prog, pre) = self
            .program
            .split_first()
            .ok_or_else(|| anyhow!("empty command for {}", self.name.as_str()))?;
        let mut cmd = Command::new(prog);
        cmd.args(pre)
            .args(&self.args)
            .stdin(std::process::Stdio::null());
        // A process group of its own: the terminal's Ctrl-C reaches the launcher alone, which
        // then drains the graph (source first) instead of every stage stopping at once.
        cmd.process_group(0);
        #[cfg(target_os = "linux")]
        {
            let launcher = std::process::id() as libc::pid_t;
            // SAFETY: prctl and getppid are async-signal-safe, as pre_exec requires. Out of
            // the terminal's group, the stages must still end with the launcher, even one
            // killed with SIGKILL: the kernel sends them SIGTERM when it dies.
            unsafe {
                cmd.pre_exec(move || {
                    libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                    if libc::getppid() != launcher {
                        // The launcher died before prctl took hold.
                        libc::raise(libc::SIGTERM);
                    }
                    Ok(())
                });
            }
        }
        let child = cmd
            .spawn()
            .with_context(|| format!("start {} ({prog})", self.name.as_str()))?;
        self.pid = child.id();
        self.child = Some(child);
        tracing::debug!(
            stage = self.name.as_str(),
            replica = self.replica,
            pid = self.pid,
            "started"
        );
        Ok(())
    }
}

/// Where the stage programs are: beside this executable.
fn stage_program(stage: StageId) -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe().context("locate the depthflow executable")?;
    let dir = exe
        .parent()
        .ok_or_else(|| anyhow!("executable has no folder"))?;
    let p = dir.join(format!("depthflow-{}", stage.name()));
    if !p.exists() {
        bail!(
            "stage program {} not found: build every stage with `cargo build --release --workspace`",
            p.display()
        );
    }
    Ok(p)
}

/// The manifest used when none is given: `deploy/pipelines/default.toml` if it is there
/// (a checkout), else the same graph built in.
pub fn default_manifest() -> anyhow::Result<Manifest> {
    let candidates = [
        PathBuf::from("deploy/pipelines/default.toml"),
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/pipelines/default.toml"),
    ];
    for c in candidates {
        if c.exists() {
            return Manifest::load(&c);
        }
    }
    Manifest::parse(include_str!("../../../deploy/pipelines/default.toml"))
}

/// Runs the graph; returns the summary once it has stopped.
pub fn up(mut manifest: Manifest, opts: &UpOptions) -> anyhow::Result<Summary> {
    if let Some(until) = opts.until {
        manifest.truncate(until)?;
    }
    if let Some(q) = opts.qos {
        manifest.pipeline.qos = q;
        manifest.edges.clear();
    }
    let prefix = opts
        .prefix
        .clone()
        .unwrap_or_else(|| manifest.pipeline.prefix.clone());
    let source = opts
        .source
        .clone()
        .or_else(|| manifest.pipeline.source.clone())
        .ok_or_else(|| anyhow!("no source: give --source FORMAT:PATH (or pipeline.source)"))?;
    let last = manifest.last_stage();
    let last_edge = last.output().ok_or_else(|| anyhow!("no output edge"))?;
    let iox = manifest.pipeline.iceoryx2_config.clone();
    let model = opts
        .model
        .clone()
        .or_else(|| manifest.pipeline.model.clone());

    let node = depthflow_runtime::tool_node(&format!("up-{}", std::process::id()), iox.as_deref())?;
    let stats_sub = open_stats_subscriber(&node, &prefix)?;
    let mut metrics = match opts.metrics {
        Some(addr) => Some(crate::observe::MetricsServer::start(addr)?),
        None => None,
    };

    // Build the processes upstream first: a subscriber created after its publisher is
    // connected from the start, whereas one created before stays unconnected until it next
    // looks at its queue (and iceoryx2 drops what does not fit meanwhile, even on a lossless
    // edge). The source waits at the start gate until everything, the launcher's tap
    // included, is up.
    let mut procs: Vec<Proc> = Vec::new();
    for (i, spec) in manifest.stages.iter().enumerate() {
        let stage = StageId::from_name(&spec.name).ok_or_else(|| anyhow!("stage {}", spec.name))?;
        let qos_in = if i == 0 {
            Qos::Lossless
        } else {
            manifest.qos(StageId::PIPELINE[i - 1].output().unwrap_or(Edge::RawDepth))
        };
        let qos_out = manifest.qos(stage.output().unwrap_or(Edge::RawDepth));
        let mut config = spec.config.clone();
        if let Some(m) = &model
            && matches!(
                stage,
                StageId::Descriptor | StageId::Reduce | StageId::Classify
            )
        {
            config.insert("model".into(), toml::Value::String(m.display().to_string()));
        }
        let program = match &spec.command {
            Some(c) if !c.is_empty() => c.clone(),
            _ => vec![stage_program(stage)?.display().to_string()],
        };
        for replica in 0..spec.replicas {
            let mut args = vec![
                "--prefix".into(),
                prefix.clone(),
                "--replica".into(),
                replica.to_string(),
                "--replicas".into(),
                spec.replicas.to_string(),
                "--qos-in".into(),
                qos_in.to_string(),
                "--qos-out".into(),
                qos_out.to_string(),
                "--stats-interval-ms".into(),
                manifest.pipeline.stats_interval_ms.to_string(),
                "--config".into(),
                toml::to_string(&config).context("stage config")?,
            ];
            if let Some(c) = &iox {
                args.push("--iceoryx2-config".into());
                args.push(c.display().to_string());
            }
            if stage == StageId::Ingest {
                args.push("--wait-start".into());
                args.extend(["--source".into(), source.clone()]);
                if let Some(n) = opts.frames {
                    args.extend(["--frames".into(), n.to_string()]);
                }
                if opts.looping {
                    args.push("--loop".into());
                }
                if let Some(r) = &opts.rate {
                    args.extend(["--rate".into(), r.clone()]);
                }
                if opts.realtime {
                    args.push("--realtime".into());
                }
                if let Some(s) = opts.depth_scale {
                    args.extend(["--depth-scale".into(), s.to_string()]);
                }
            }
            procs.push(Proc {
                stage,
                name: stage.name().to_string(),
                side: false,
                replica,
                replicas: spec.replicas,
                args,
                program: program.clone(),
                child: None,
                pid: 0,
                restarts: 0,
                restart_at: None,
                backoff: Duration::from_millis(manifest.restart.backoff_ms),
            });
        }
    }

    // Downstream of everything: the ROS 2 bridge taps edges the stages have created.
    if let Some(p) = ros2_bridge(&manifest, opts, &prefix, iox.as_deref())? {
        procs.push(p);
    }

    let mut latest: BTreeMap<(u16, u16), StageStats> = BTreeMap::new();
    let ready_timeout = opts.ready_timeout.unwrap_or(Duration::from_secs(60));
    let result = (|| -> anyhow::Result<()> {
        for p in procs.iter_mut() {
            p.spawn()?;
            wait_ready(p, &stats_sub, &mut latest, ready_timeout)?;
        }
        Ok(())
    })();
    let result = result.and_then(|()| {
        let sink = outputs::Sink::open(
            &node,
            &prefix,
            last_edge,
            manifest.qos(last_edge),
            opts.out.clone(),
            opts.print_detections,
        )?;
        depthflow_runtime::open_start_gate(&node, &prefix)?;
        // A restarted source must not wait for a start event that was sent long ago.
        for p in procs.iter_mut() {
            p.args.retain(|a| a != "--wait-start");
        }
        Ok(sink)
    });
    let sink = match result {
        Ok(sink) => sink,
        Err(e) => {
            let _ = stop_all(&mut procs);
            return Err(e);
        }
    };
    tracing::info!(
        "graph up: {} processes, source {source}, last stage {}",
        procs.len(),
        last.name()
    );
    let wall_start = Instant::now();

    // Supervise: wake on the sink's events and every 100 ms for stats and child exits.
    let waitset = iceoryx2::prelude::WaitSetBuilder::new()
        .create::<iceoryx2::prelude::ipc::Service>()
        .map_err(|e| anyhow!("waitset: {e:?}"))?;
    let sink_guard = waitset
        .attach_notification(sink.listener())
        .map_err(|e| anyhow!("attach: {e:?}"))?;
    let tick = waitset
        .attach_interval(Duration::from_millis(100))
        .map_err(|e| anyhow!("attach: {e:?}"))?;
    let mut e2e = LatencyHistogram::new();
    let mut failure: Option<anyhow::Error> = None;
    let mut last_progress = Instant::now();
    let mut last_count = 0u64;
    let policy = manifest.restart.clone();
    let ingest_key = (StageId::Ingest as u16, 0u16);

    // Ctrl-C (or SIGTERM) drains: the source ends its stream, the frames already sent run
    // through, then the stages stop. A second one stops at once.
    let mut draining: Option<Instant> = None;
    let mut signals = depthflow_runtime::termination_count();
    let run = loop {
        let run = waitset.wait_and_process(|id| {
            let mut step = || -> anyhow::Result<bool> {
                if id.has_event_from(&sink_guard) || id.has_event_from(&tick) {
                    while let Some(ev) = sink.poll()? {
                        if let SinkEvent::Frame { capture_mono_ns } = ev
                            && capture_mono_ns > 0
                        {
                            e2e.record(mono_ns().saturating_sub(capture_mono_ns));
                        }
                    }
                }
                if !id.has_event_from(&tick) {
                    return Ok(true);
                }
                drain_stats(&stats_sub, &mut latest);
                if let Some(m) = metrics.as_mut() {
                    m.update(latest.values().copied().collect(), &e2e);
                }
                supervise(&mut procs, &policy)?;
                let side_pids: Vec<u32> = procs.iter().filter(|p| p.side).map(|p| p.pid).collect();
                let done = sink.frames();
                if done != last_count {
                    last_count = done;
                    last_progress = Instant::now();
                }
                if let Some(n) = opts.frames
                    && done >= n
                {
                    return Ok(false);
                }
                let ingest = latest.get(&ingest_key);
                if let Some(since) = draining
                    && ingest.is_none_or(|s| s.state != STATE_FINISHED)
                    && since.elapsed() > Duration::from_secs(3)
                {
                    tracing::warn!(
                        "the source did not end its stream within 3 s of the request (does it \
                         listen to the control service?); stopping without draining"
                    );
                    return Ok(false);
                }
                if let Some(ing) = ingest
                    && ing.state == STATE_FINISHED
                {
                    let lost: u64 = latest
                        .iter()
                        .filter(|(k, s)| **k != ingest_key && !side_pids.contains(&s.pid))
                        .map(|(_, s)| s.rejected + s.dropped)
                        .sum::<u64>()
                        + sink.dropped()
                        + sink.rejected();
                    if done + lost >= ing.frames_out {
                        return Ok(false);
                    }
                    // Frames inside a killed process are lost without a count; after a restart
                    // the graph cannot drain to the last frame, so give up waiting sooner.
                    let patience = if draining.is_some() || procs.iter().any(|p| p.restarts > 0) {
                        Duration::from_secs(3)
                    } else {
                        Duration::from_secs(30)
                    };
                    if last_progress.elapsed() > patience {
                        tracing::warn!(
                            "source finished but the graph made no progress for {patience:?}; \
                             stopping ({done} of {} frames arrived)",
                            ing.frames_out
                        );
                        return Ok(false);
                    }
                }
                Ok(true)
            };
            match step() {
                Ok(true) if depthflow_runtime::termination_count() > signals => {
                    iceoryx2::prelude::CallbackProgression::Stop
                }
                Ok(true) => iceoryx2::prelude::CallbackProgression::Continue,
                Ok(false) => iceoryx2::prelude::CallbackProgression::Stop,
                Err(e) => {
                    failure = Some(e);
                    iceoryx2::prelude::CallbackProgression::Stop
                }
            }
        });
        depthflow_runtime::note_waitset_result(&run);
        let now = depthflow_runtime::termination_count();
        if now == signals || failure.is_some() || run.is_err() {
            break run;
        }
        signals = now;
        if draining.is_some() {
            tracing::info!("interrupted again: stopping without draining");
            break run;
        }
        if let Err(e) = depthflow_runtime::send_end_of_stream(&node, &prefix) {
            tracing::warn!("could not ask the source to end its stream ({e:#}); stopping");
            break run;
        }
        tracing::info!(
            "interrupted: draining the frames in flight ({} so far; interrupt again to stop at once)",
            sink.frames()
        );
        draining = Some(Instant::now());
        last_progress = Instant::now();
    };
    let wall_s = wall_start.elapsed().as_secs_f64();
    // Fresh stats before stopping, then stop upstream first.
    std::thread::sleep(Duration::from_millis(50));
    drain_stats(&stats_sub, &mut latest);
    let clean = stop_all(&mut procs);
    drain_stats(&stats_sub, &mut latest);
    while let Ok(Some(_)) = sink.poll() {}

    if let Some(e) = failure {
        return Err(e);
    }
    run.map_err(|e| anyhow!("waitset: {e:?}"))?;
    if !clean {
        bail!("a stage did not stop cleanly (see the log above)");
    }

    let mut stages: Vec<StageSummary> = latest
        .values()
        .filter(|s| s.state >= STATE_RUNNING || s.state == STATE_STOPPED)
        .map(|s| StageSummary::from_stats(s, opts.with_resources))
        .collect();
    for s in &mut stages {
        if let Some(p) = procs
            .iter()
            .find(|p| p.name.as_str() == s.name && p.replica == s.replica)
        {
            s.restarts = p.restarts;
        }
    }
    stages.sort_by_key(|s| s.order_key());
    let frames = sink.frames();
    let summary = Summary {
        frames,
        wall_s: (wall_s * 1000.0).round() / 1000.0,
        fps: opts
            .with_resources
            .then(|| ((frames as f64 / wall_s.max(1e-9)) * 100.0).round() / 100.0),
        stages,
        end_to_end_ms: LatencyMs::from(&e2e.summary()),
    };
    if let Some(path) = &opts.summary_json {
        let text = serde_json::to_string_pretty(&summary)?;
        std::fs::write(path, text + "\n").with_context(|| format!("write {}", path.display()))?;
    }
    Ok(summary)
}

/// The ROS 2 bridge node (`depthflow-ros2` beside this program) when `--ros2` or the
/// manifest's `[ros2] enabled` asks for it: it taps the detections edge (when the graph has
/// one) and the cleaned depth (raw depth when the graph ends at ingest) with the QoS the graph
/// runs them with, and gets the `[ros2]` table as its configuration (checked here first, so a
/// typo stops `up` before anything starts).
fn ros2_bridge(
    manifest: &Manifest,
    opts: &UpOptions,
    prefix: &str,
    iox: Option<&Path>,
) -> anyhow::Result<Option<Proc>> {
    let config = depthflow_ros2_bridge::BridgeConfig::from_table(manifest.ros2.as_ref())
        .map_err(|e| anyhow!("manifest {e}"))?;
    if !(opts.ros2 || config.enabled) {
        return Ok(None);
    }
    let exe = std::env::current_exe().context("locate the depthflow executable")?;
    let program = exe.with_file_name("depthflow-ros2");
    if !program.exists() {
        bail!(
            "{} not found: the ROS 2 bridge needs the `ros2` feature \
             (`cargo build --release --workspace --bins --features ros2`)",
            program.display()
        );
    }
    let has = |s: StageId| manifest.stages.iter().any(|x| x.name == s.name());
    let detections = if has(StageId::Classify) {
        manifest.qos(Edge::Detections).to_string()
    } else {
        "off".into()
    };
    let depth_edge = if has(StageId::Preprocess) {
        Edge::CleanDepth
    } else {
        Edge::RawDepth
    };
    let mut args = vec![
        "--prefix".into(),
        prefix.to_string(),
        "--stats-interval-ms".into(),
        manifest.pipeline.stats_interval_ms.to_string(),
        "--config".into(),
        toml::to_string(&manifest.ros2.clone().unwrap_or_default()).context("[ros2]")?,
        "--detections-qos".into(),
        detections,
        "--depth-edge".into(),
        depth_edge.name().into(),
        "--depth-qos".into(),
        manifest.qos(depth_edge).to_string(),
    ];
    if let Some(c) = iox {
        args.extend(["--iceoryx2-config".into(), c.display().to_string()]);
    }
    Ok(Some(Proc {
        stage: StageId::External,
        name: "ros2".into(),
        side: true,
        replica: 0,
        replicas: 1,
        args,
        program: vec![program.display().to_string()],
        child: None,
        pid: 0,
        restarts: 0,
        restart_at: None,
        backoff: Duration::from_millis(manifest.restart.backoff_ms),
    }))
}

fn drain_stats(
    sub: &iceoryx2::port::subscriber::Subscriber<iceoryx2::prelude::ipc::Service, StageStats, ()>,
    latest: &mut BTreeMap<(u16, u16), StageStats>,
) {
    while let Ok(Some(sample)) = sub.receive() {
        let s = *sample.payload();
        if s.validate().is_err() {
            continue;
        }
        let key = (s.stage, s.replica);
        // A restarted replica starts its counters again; keep the newest process's sample.
        match latest.get(&key) {
            Some(old) if old.pid == s.pid && old.mono_ns > s.mono_ns => {}
            _ => {
                latest.insert(key, s);
            }
        }
    }
}

fn wait_ready(
    p: &mut Proc,
    stats: &iceoryx2::port::subscriber::Subscriber<iceoryx2::prelude::ipc::Service, StageStats, ()>,
    latest: &mut BTreeMap<(u16, u16), StageStats>,
    timeout: Duration,
) -> anyhow::Result<()> {
    let start = Instant::now();
    loop {
        drain_stats(stats, latest);
        if let Some(s) = latest.get(&(p.stage as u16, p.replica))
            && s.pid == p.pid
            && s.state >= STATE_RUNNING
        {
            return Ok(());
        }
        if let Some(child) = p.child.as_mut()
            && let Ok(Some(status)) = child.try_wait()
        {
            bail!(
                "{} replica {} exited during start-up ({status})",
                p.name.as_str(),
                p.replica
            );
        }
        if termination_requested() {
            bail!("interrupted during start-up");
        }
        if start.elapsed() > timeout {
            bail!(
                "{} replica {} not ready after {:?}",
                p.name.as_str(),
                p.replica,
                timeout
            );
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Restarts stages that exited unexpectedly, with exponential backoff.
fn supervise(
    procs: &mut [Proc],
    policy: &depthflow_runtime::manifest::RestartPolicy,
) -> anyhow::Result<()> {
    if termination_requested() {
        // Stopping: an exit now is not restarted (a signal sent to every process, e.g.
        // systemd's KillMode=control-group, ends the stages too, and that is expected).
        return Ok(());
    }
    for p in procs.iter_mut() {
        if let Some(at) = p.restart_at {
            if Instant::now() >= at {
                p.restart_at = None;
                p.restarts += 1;
                tracing::warn!(
                    stage = p.name.as_str(),
                    replica = p.replica,
                    restart = p.restarts,
                    "restarting"
                );
                p.spawn()?;
            }
            continue;
        }
        let Some(child) = p.child.as_mut() else {
            continue;
        };
        let Ok(Some(status)) = child.try_wait() else {
            continue;
        };
        p.child = None;
        let wanted = match policy.mode {
            RestartMode::Never => false,
            RestartMode::OnFailure => !status.success(),
            RestartMode::Always => true,
        };
        if !wanted || p.restarts >= policy.max_restarts {
            bail!(
                "{} replica {} of {} exited ({status}); restart policy gives up",
                p.name.as_str(),
                p.replica,
                p.replicas
            );
        }
        tracing::warn!(
            stage = p.name.as_str(),
            replica = p.replica,
            "exited ({status}); restarting in {:?}",
            p.backoff
        );
        p.restart_at = Some(Instant::now() + p.backoff);
        p.backoff = (p.backoff * 2).min(Duration::from_millis(policy.backoff_max_ms));
    }
    Ok(())
}

/// SIGTERM to every process, upstream first; SIGKILL after 10 s. True if every process
/// exited with status 0.
fn stop_all(procs: &mut [Proc]) -> bool {
    let mut clean = true;
    // procs are stored upstream-first; stop the source first so nothing new flows.
    for p in procs.iter_mut() {
        if let Some(child) = p.child.as_ref() {
            // SAFETY: kill(2) on the pid of a child we own.
            unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
        }
    }
    let deadline = Instant::now() + Duration::from_secs(10);
    for p in procs.iter_mut() {
        let Some(child) = p.child.as_mut() else {
            continue;
        };
        loop {
            match child.try_wait() {
                Ok(Some(status)) => {
                    if !status.success() {
                        clean = false;
                        tracing::warn!(
                            stage = p.name.as_str(),
                            replica = p.replica,
                            "exited with {status}"
                        );
                    }
                    break;
                }
                Ok(None) if Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(10))
                }
                _ => {
                    clean = false;
                    tracing::warn!(stage = p.name.as_str(), "did not stop; killing");
                    let _ = child.kill();
                    let _ = child.wait();
                    break;
                }
            }
        }
        p.child = None;
    }
    clean
}
