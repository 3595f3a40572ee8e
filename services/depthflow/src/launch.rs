//! `depthflow up`: starts every stage of a manifest as its own process, waits until all are
//! ready, supervises them, watches the last edge, and stops everything cleanly.

use crate::outputs::{self, SinkEvent};
use crate::summary::{LatencyMs, NodeSummary, StageSummary, Summary};
use anyhow::{Context, anyhow, bail};
use depthflow_contract::{
    Edge, Qos, STATE_FINISHED, STATE_RUNNING, STATE_STOPPED, StageId, StageStats,
};
use depthflow_runtime::manifest::{
    Manifest, NodeSpec, Ready, RestartMode, STARTED_GRACE, expand_placeholders,
};
use depthflow_runtime::{
    LatencyHistogram, STAGE_ARGS_ENV, StageArgs, mono_ns, open_stats_subscriber,
    termination_requested,
};
use std::collections::BTreeMap;
use std::os::unix::process::{CommandExt, ExitStatusExt};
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
    /// Nodes added by flags (bridges, viewers: [`NodeSpec::builtin`]), started after the
    /// manifest's own.
    pub nodes: Vec<NodeSpec>,
}

/// Latest stats sample per (stage id, replica, name): external stages and nodes share an id.
type StatsMap = BTreeMap<(u16, u16, String), StageStats>;

fn stats_key(s: &StageStats) -> (u16, u16, String) {
    (s.stage, s.replica, s.name())
}

/// What a supervised process is to the graph.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Role {
    Stage(StageId),
    Node,
}

struct Proc {
    role: Role,
    /// The stage's name or the node's.
    name: String,
    replica: u16,
    replicas: u16,
    /// Everything the process is told, handed over as one JSON object.
    args: StageArgs,
    /// The program and its arguments before placeholders are replaced; `None`: the stage's
    /// own program beside `depthflow` (given `--stage-args`).
    command: Option<Vec<String>>,
    env: BTreeMap<String, String>,
    manifest_dir: PathBuf,
    ready: Ready,
    /// Full names of the services a node publishes (`ready = "services"`).
    publishes: Vec<String>,
    restart_mode: RestartMode,
    /// A node the restart policy gives up on stops the graph.
    required: bool,
    child: Option<Child>,
    pid: u32,
    spawned_ns: u64,
    restarts: u32,
    restart_at: Option<Instant>,
    backoff: Duration,
    /// Why a node no longer runs (it finished, or the policy gave up on it).
    ended: Option<String>,
}

impl Proc {
    fn is_node(&self) -> bool {
        self.role == Role::Node
    }

    /// The value of a command placeholder (see [`NodeSpec::command`]).
    fn placeholder(&self, key: &str) -> Option<String> {
        Some(match key {
            "prefix" => self.args.prefix.clone(),
            "name" => self.name.clone(),
            "replica" => self.replica.to_string(),
            "replicas" => self.replicas.to_string(),
            "config" => self.args.config.clone(),
            "stage_args" => self.args.to_json(),
            "stats_interval_ms" => self.args.stats_interval_ms.to_string(),
            "iceoryx2_config" => self
                .args
                .iceoryx2_config
                .as_ref()
                .map(|p| p.display().to_string())
                .unwrap_or_default(),
            "manifest_dir" => self.manifest_dir.display().to_string(),
            "bin_dir" => bin_dir().ok()?.display().to_string(),
            _ => return None,
        })
    }

    fn argv(&self) -> anyhow::Result<Vec<String>> {
        match &self.command {
            None => {
                let Role::Stage(stage) = self.role else {
                    bail!("node {} has no command", self.name);
                };
                Ok(vec![
                    stage_program(stage)?.display().to_string(),
                    "--stage-args".into(),
                    self.args.to_json(),
                ])
            }
            Some(c) => c
                .iter()
                .map(|a| expand_placeholders(a, |k| self.placeholder(k)))
                .collect(),
        }
    }

    fn spawn(&mut self) -> anyhow::Result<()> {
        let argv = self
            .argv()
            .with_context(|| format!("command of {}", self.name))?;
        let (prog, rest) = argv
            .split_first()
            .ok_or_else(|| anyhow!("empty command for {}", self.name))?;
        let mut cmd = Command::new(prog);
        cmd.args(rest).stdin(std::process::Stdio::null());
        // What every process of the graph is told, whatever its language.
        cmd.env(STAGE_ARGS_ENV, self.args.to_json())
            .env("DEPTHFLOW_PREFIX", &self.args.prefix)
            .env("DEPTHFLOW_NODE_NAME", &self.name)
            .env("DEPTHFLOW_CONFIG", &self.args.config)
            .env(
                "DEPTHFLOW_STATS_INTERVAL_MS",
                self.args.stats_interval_ms.to_string(),
            );
        match &self.args.iceoryx2_config {
            Some(c) => cmd.env("DEPTHFLOW_ICEORYX2_CONFIG", c),
            None => cmd.env_remove("DEPTHFLOW_ICEORYX2_CONFIG"),
        };
        cmd.envs(&self.env);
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
        self.spawned_ns = mono_ns();
        let child = cmd
            .spawn()
            .with_context(|| format!("start {} ({prog})", self.name))?;
        self.pid = child.id();
        self.child = Some(child);
        tracing::debug!(
            name = %self.name,
            replica = self.replica,
            pid = self.pid,
            "started"
        );
        Ok(())
    }

    /// This process's newest stats sample: its pid's, or (a wrapper such as `sh -c` has
    /// another pid) one under its name published since it was started.
    fn stats<'a>(&self, latest: &'a StatsMap) -> Option<&'a StageStats> {
        latest.values().find(|s| {
            s.replica == self.replica
                && (s.pid == self.pid || (s.name() == self.name && s.mono_ns >= self.spawned_ns))
        })
    }
}

/// The folder of this executable, where the stage programs and built-in nodes are.
fn bin_dir() -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe().context("locate the depthflow executable")?;
    Ok(exe
        .parent()
        .ok_or_else(|| anyhow!("executable has no folder"))?
        .to_path_buf())
}

/// Where the stage programs are: beside this executable.
fn stage_program(stage: StageId) -> anyhow::Result<PathBuf> {
    let p = bin_dir()?.join(format!("depthflow-{}", stage.name()));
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
    manifest.nodes.extend(opts.nodes.iter().cloned());
    manifest
        .check()
        .context("manifest with the nodes of the flags")?;
    manifest.check_reads()?;
    if let Some(q) = opts.qos {
        manifest.pipeline.qos = q;
        manifest.edges.clear();
    }
    let prefix = opts
        .prefix
        .clone()
        .unwrap_or_else(|| manifest.pipeline.prefix.clone());
    // --source, else the ingest stage's own `source` key, else the pipeline's.
    let ingest_source = manifest
        .stages
        .first()
        .and_then(|s| s.config.get("source"))
        .and_then(|v| v.as_str())
        .map(str::to_string);
    let source = opts
        .source
        .clone()
        .or(ingest_source)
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
    // edge). The nodes come after the stages. The source waits at the start gate until
    // everything, the nodes and the launcher's tap included, is up.
    let base_args = StageArgs {
        prefix: prefix.clone(),
        stats_interval_ms: manifest.pipeline.stats_interval_ms,
        iceoryx2_config: iox.clone(),
        ..Default::default()
    };
    let backoff = Duration::from_millis(manifest.restart.backoff_ms);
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
        if stage == StageId::Ingest {
            // The source finds its options in its configuration (IngestConfig), a
            // swapped-in source too.
            source_options(&mut config, &source, opts);
        }
        let command = spec.command.clone().filter(|c| !c.is_empty());
        for replica in 0..spec.replicas {
            let args = StageArgs {
                name: command.as_ref().map(|_| stage.name().to_string()),
                replica,
                replicas: spec.replicas,
                qos_in,
                qos_out,
                config: toml::to_string(&config).context("stage config")?,
                wait_start: stage == StageId::Ingest,
                ..base_args.clone()
            };
            procs.push(Proc {
                role: Role::Stage(stage),
                name: stage.name().to_string(),
                replica,
                replicas: spec.replicas,
                args,
                command: command.clone(),
                env: BTreeMap::new(),
                manifest_dir: manifest.dir.clone(),
                ready: spec.ready.unwrap_or(Ready::Stats),
                publishes: vec![],
                restart_mode: manifest.restart.mode,
                required: true,
                child: None,
                pid: 0,
                spawned_ns: 0,
                restarts: 0,
                restart_at: None,
                backoff,
                ended: None,
            });
        }
    }
    for n in &manifest.nodes {
        let args = StageArgs {
            name: Some(n.name.clone()),
            config: toml::to_string(&n.config)
                .with_context(|| format!("node {} config", n.name))?,
            ..base_args.clone()
        };
        procs.push(Proc {
            role: Role::Node,
            name: n.name.clone(),
            replica: 0,
            replicas: 1,
            args,
            command: Some(n.command.clone()),
            env: n.env.clone(),
            manifest_dir: manifest.dir.clone(),
            ready: n.ready(),
            publishes: n
                .publishes
                .iter()
                .map(|p| format!("{prefix}/{p}"))
                .collect(),
            restart_mode: n.restart.unwrap_or(manifest.restart.mode),
            required: n.required,
            child: None,
            pid: 0,
            spawned_ns: 0,
            restarts: 0,
            restart_at: None,
            backoff,
            ended: None,
        });
    }
    let stage_names: Vec<String> = manifest.stages.iter().map(|s| s.name.clone()).collect();

    let mut latest = StatsMap::new();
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
            p.args.wait_start = false;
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
        "graph up: {} processes ({} nodes), source {source}, last stage {}",
        procs.len(),
        procs.iter().filter(|p| p.is_node()).count(),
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
    let is_stage = |s: &StageStats| stage_names.contains(&s.name());
    let ingest_of = |latest: &StatsMap| {
        latest
            .values()
            .find(|s| s.stage == StageId::Ingest as u16 && s.replica == 0 && is_stage(s))
            .copied()
    };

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
                let ingest = ingest_of(&latest);
                let ingest = ingest.as_ref();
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
                        .values()
                        .filter(|s| is_stage(s) && s.stage != StageId::Ingest as u16)
                        .map(|s| s.rejected + s.dropped)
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
        .filter(|s| is_stage(s) && (s.state >= STATE_RUNNING || s.state == STATE_STOPPED))
        .map(|s| StageSummary::from_stats(s, opts.with_resources))
        .collect();
    for s in &mut stages {
        if let Some(p) = procs
            .iter()
            .find(|p| !p.is_node() && p.name == s.name && p.replica == s.replica)
        {
            s.restarts = p.restarts;
        }
    }
    stages.sort_by_key(|s| s.order_key());
    let nodes: Vec<NodeSummary> = procs
        .iter()
        .filter(|p| p.is_node())
        .map(|p| NodeSummary {
            name: p.name.clone(),
            pid: p.pid,
            restarts: p.restarts,
            ended: p.ended.clone(),
            stats: p
                .stats(&latest)
                .map(|s| StageSummary::from_stats(s, opts.with_resources)),
        })
        .collect();
    let frames = sink.frames();
    let summary = Summary {
        frames,
        wall_s: (wall_s * 1000.0).round() / 1000.0,
        fps: opts
            .with_resources
            .then(|| ((frames as f64 / wall_s.max(1e-9)) * 100.0).round() / 100.0),
        stages,
        nodes,
        end_to_end_ms: LatencyMs::from(&e2e.summary()),
    };
    if let Some(path) = &opts.summary_json {
        let text = serde_json::to_string_pretty(&summary)?;
        std::fs::write(path, text + "\n").with_context(|| format!("write {}", path.display()))?;
    }
    Ok(summary)
}

fn drain_stats(
    sub: &iceoryx2::port::subscriber::Subscriber<iceoryx2::prelude::ipc::Service, StageStats, ()>,
    latest: &mut StatsMap,
) {
    while let Ok(Some(sample)) = sub.receive() {
        let s = *sample.payload();
        if s.validate().is_err() {
            continue;
        }
        let key = stats_key(&s);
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
    latest: &mut StatsMap,
    timeout: Duration,
) -> anyhow::Result<()> {
    let start = Instant::now();
    let what = if p.is_node() {
        format!("node {}", p.name)
    } else {
        format!("{} replica {}", p.name, p.replica)
    };
    loop {
        drain_stats(stats, latest);
        let ready = match p.ready {
            Ready::Stats => p.stats(latest).is_some_and(|s| s.state >= STATE_RUNNING),
            Ready::Services => {
                let existing = service_names();
                p.publishes.iter().all(|s| existing.contains(s))
            }
            Ready::Started => start.elapsed() >= STARTED_GRACE,
        };
        if let Some(child) = p.child.as_mut()
            && let Ok(Some(status)) = child.try_wait()
        {
            bail!("{what} exited during start-up ({status})");
        }
        if ready {
            return Ok(());
        }
        if termination_requested() {
            bail!("interrupted during start-up");
        }
        if start.elapsed() > timeout {
            let waited = match p.ready {
                Ready::Stats => "its first stats sample".to_string(),
                Ready::Services => format!("its services {}", p.publishes.join(", ")),
                Ready::Started => "its start".to_string(),
            };
            bail!("{what} not ready after {timeout:?} (waited for {waited})");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The source options of `up` as configuration keys (`source`, `frames`, `loop`, `rate`,
/// `realtime`, `depth_scale`): a flag given overrides the manifest's `[stage.config]`.
fn source_options(config: &mut toml::Table, source: &str, opts: &UpOptions) {
    use toml::Value;
    config.insert("source".into(), Value::String(source.into()));
    if let Some(n) = opts.frames {
        config.insert("frames".into(), Value::Integer(n as i64));
    }
    if opts.looping {
        config.insert("loop".into(), Value::Boolean(true));
    }
    if let Some(r) = &opts.rate {
        config.insert("rate".into(), Value::String(r.clone()));
    }
    if opts.realtime {
        config.insert("realtime".into(), Value::Boolean(true));
    }
    if let Some(s) = opts.depth_scale {
        config.insert("depth_scale".into(), Value::Float(s));
    }
}

/// Names of every iceoryx2 service there is.
fn service_names() -> std::collections::BTreeSet<String> {
    use iceoryx2::prelude::*;
    let mut names = std::collections::BTreeSet::new();
    let _ = ipc::Service::list(Config::global_config(), |s| {
        names.insert(s.static_details.name().to_string());
        CallbackProgression::Continue
    });
    names
}

/// Restarts stages and nodes that exited unexpectedly, with exponential backoff. A node that
/// finished (exit 0 when only failures are restarted) is left alone; one the policy gives up
/// on stops the graph unless it is not `required`.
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
                    name = %p.name,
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
        let wanted = match p.restart_mode {
            RestartMode::Never => false,
            RestartMode::OnFailure => !status.success(),
            RestartMode::Always => true,
        };
        if p.is_node() && !wanted && status.success() {
            tracing::info!(node = %p.name, "finished ({status})");
            p.ended = Some(format!("finished ({status})"));
            continue;
        }
        if !wanted || p.restarts >= policy.max_restarts {
            let why = format!("exited ({status}); restart policy gives up");
            if p.is_node() && !p.required {
                tracing::error!(node = %p.name, "{why}; the graph goes on without it");
                p.ended = Some(why);
                continue;
            }
            if p.is_node() {
                bail!("node {} {why}", p.name);
            }
            bail!("{} replica {} of {} {why}", p.name, p.replica, p.replicas);
        }
        tracing::warn!(
            name = %p.name,
            replica = p.replica,
            "exited ({status}); restarting in {:?}",
            p.backoff
        );
        p.restart_at = Some(Instant::now() + p.backoff);
        p.backoff = (p.backoff * 2).min(Duration::from_millis(policy.backoff_max_ms));
    }
    Ok(())
}

/// SIGTERM to every stage, upstream first, then (once the stages are gone, so they have
/// seen the last outputs) to every node; SIGKILL after 10 s. True if every stage exited with
/// status 0 and every node with 0 or by the SIGTERM it was sent.
fn stop_all(procs: &mut [Proc]) -> bool {
    let (nodes, stages): (Vec<&mut Proc>, Vec<&mut Proc>) =
        procs.iter_mut().partition(|p| p.is_node());
    let a = stop_group(stages);
    let b = stop_group(nodes);
    a && b
}

fn stop_group(mut procs: Vec<&mut Proc>) -> bool {
    let mut clean = true;
    // procs are stored upstream-first; stop the source first so nothing new flows.
    for p in procs.iter_mut() {
        if let Some(child) = p.child.as_ref() {
            // The whole process group (each child leads its own): a program that is a
            // wrapper (`sh -c ...`) takes what it started with it.
            // SAFETY: kill(2) on the process group of a child we own.
            unsafe { libc::kill(-(child.id() as i32), libc::SIGTERM) };
        }
    }
    let deadline = Instant::now() + Duration::from_secs(10);
    for p in procs.iter_mut() {
        let node = p.is_node();
        let Some(child) = p.child.as_mut() else {
            continue;
        };
        loop {
            match child.try_wait() {
                Ok(Some(status)) => {
                    let terminated = node && status.signal() == Some(libc::SIGTERM);
                    if !status.success() && !terminated {
                        clean = false;
                        tracing::warn!(name = %p.name, replica = p.replica, "exited with {status}");
                    }
                    break;
                }
                Ok(None) if Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(10))
                }
                _ => {
                    clean = false;
                    tracing::warn!(name = %p.name, "did not stop; killing");
                    // SAFETY: as above.
                    unsafe { libc::kill(-(child.id() as i32), libc::SIGKILL) };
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
