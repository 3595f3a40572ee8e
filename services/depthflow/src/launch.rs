//! `depthflow up`: starts every stage of a manifest as its own process, waits until all are
//! ready, supervises them, watches the last edge, and stops everything cleanly.

use crate::outputs::{self, SinkEvent};
use crate::summary::{Incarnation, LatencyMs, NodeSummary, SequenceSet, StageSummary, Summary};
use anyhow::{Context, anyhow, bail};
use depthflow_contract::{
    Edge, FrameHeader, Qos, STATE_BLOCKED, STATE_FINISHED, STATE_RUNNING, STATE_STOPPED, StageId,
    StageStats,
};
use depthflow_runtime::manifest::{
    Manifest, NodeSpec, Ready, RestartMode, RestartPolicy, STARTED_GRACE, expand_placeholders,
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
    /// Stop (draining, as on Ctrl-C) after the graph has run this long.
    pub run_for: Option<Duration>,
    /// Read every stage process's RSS, open file descriptors and CPU time from `/proc` this
    /// often (and once at the end) into the summary's `resources` (`bench --soak`).
    pub sample_every: Option<Duration>,
    /// Nodes beside the stages (Zenoh bridge, Foxglove server).
    pub nodes: crate::nodes::NodeArgs,
    /// `[[node]]`s added in code (e.g. [`NodeSpec::builtin`]), started after the manifest's
    /// own and supervised like them.
    pub node_specs: Vec<NodeSpec>,
}

/// What a supervised process is to the graph.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Role {
    /// One of the six stages: its own program or a `command` swapped in.
    Stage,
    /// A node `depthflow` ships (`--zenoh`, `--foxglove`, `--ros2`): listed with the stages
    /// in the summary (stage id `External`); its losses are none of the graph's.
    Bridge,
    /// A manifest's `[[node]]`: listed under the summary's `nodes`; one that finishes, or
    /// that is not `required` and is given up on, leaves the graph running.
    Node,
}

/// How a process is started.
#[derive(Debug, Clone)]
enum Launch {
    /// The stage's own program beside `depthflow`, given `--stage-args JSON`.
    Own(StageId),
    /// A manifest's command (a swapped-in stage, a `[[node]]`), placeholders replaced.
    Command(Vec<String>),
    /// A shipped node's program and its flags, as they are.
    Argv(Vec<String>),
}

struct Proc {
    stage: StageId,
    role: Role,
    /// The stage's name, or a node's (`zenoh`, `foxglove`, a `[[node]]`'s; their stage id
    /// is `External`).
    name: String,
    replica: u16,
    replicas: u16,
    /// Everything the process is told, handed over as one JSON object (`--stage-args` to a
    /// stage's own program, `DEPTHFLOW_STAGE_ARGS` to every process).
    args: StageArgs,
    launch: Launch,
    env: BTreeMap<String, String>,
    manifest_dir: PathBuf,
    ready: Ready,
    /// Full names of the services a node publishes (`ready = "services"`).
    publishes: Vec<String>,
    restart_mode: RestartMode,
    /// A `[[node]]` the restart policy gives up on stops the graph.
    required: bool,
    child: Option<Child>,
    pid: u32,
    /// When the current process was started (`CLOCK_MONOTONIC` ns).
    spawned_ns: u64,
    restarts: u32,
    restart_at: Option<Instant>,
    backoff: Duration,
    /// Every process started for this replica, first to newest.
    incarnations: Vec<Run>,
    /// Why the launcher killed the current process (the watchdog), if it did.
    kill_reason: Option<String>,
    /// The source's first sequence in its next process (ingest only).
    first_sequence: u64,
    /// Why a `[[node]]` no longer runs (it finished, or the policy gave up on it).
    ended: Option<String>,
}

/// One process of a replica, as the launcher saw it.
struct Run {
    pid: u32,
    /// The pid its stats carry: its own, or (a wrapper such as `sh -c` has another pid) the
    /// program's that publishes under its name.
    stats_pid: u32,
    started: Instant,
    ready: Option<Instant>,
    end: Option<String>,
    ended_at_sequence: Option<u64>,
    /// When its end was noticed.
    noticed: Option<Instant>,
    /// From `noticed` to its replacement reporting running.
    replaced_in: Option<Duration>,
    first_sequence: u64,
}

impl Proc {
    /// A process not started yet, with a stage's defaults (ready on its stats, the manifest's
    /// restart mode, required, no environment or services of its own); a node overrides them.
    fn new(
        stage: StageId,
        role: Role,
        name: &str,
        args: StageArgs,
        launch: Launch,
        manifest: &Manifest,
    ) -> Proc {
        Proc {
            stage,
            role,
            name: name.to_string(),
            replica: args.replica,
            replicas: args.replicas,
            args,
            launch,
            env: BTreeMap::new(),
            manifest_dir: manifest.dir.clone(),
            ready: Ready::Stats,
            publishes: vec![],
            restart_mode: manifest.restart.mode,
            required: true,
            child: None,
            pid: 0,
            spawned_ns: 0,
            restarts: 0,
            restart_at: None,
            backoff: Duration::from_millis(manifest.restart.backoff_ms),
            incarnations: Vec::new(),
            kill_reason: None,
            first_sequence: 0,
            ended: None,
        }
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
        match &self.launch {
            Launch::Own(stage) => Ok(vec![
                stage_program(*stage)?.display().to_string(),
                "--stage-args".into(),
                self.args.to_json(),
            ]),
            Launch::Command(c) => c
                .iter()
                .map(|a| expand_placeholders(a, |k| self.placeholder(k)))
                .collect(),
            Launch::Argv(a) => Ok(a.clone()),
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
        self.incarnations.push(Run {
            pid: self.pid,
            stats_pid: self.pid,
            started: Instant::now(),
            ready: None,
            end: None,
            ended_at_sequence: None,
            noticed: None,
            replaced_in: None,
            first_sequence: self.first_sequence,
        });
        tracing::debug!(
            stage = self.name,
            replica = self.replica,
            pid = self.pid,
            "started"
        );
        Ok(())
    }

    /// Sets `key = value` in the process's configuration (replacing an earlier value).
    fn set_config(&mut self, key: &str, value: toml::Value) -> anyhow::Result<()> {
        let mut table: toml::Table = toml::from_str(&self.args.config)
            .with_context(|| format!("configuration of {}", self.name))?;
        table.insert(key.into(), value);
        self.args.config = toml::to_string(&table).context("stage config")?;
        Ok(())
    }

    /// This process's newest stats sample: its pid's, or (a wrapper such as `sh -c` has
    /// another pid) one under its name published since it was started.
    fn seen<'a>(&self, book: &'a StatsBook) -> Option<&'a Seen> {
        book.by_pid.get(&self.pid).or_else(|| {
            book.by_pid
                .values()
                .filter(|s| {
                    s.stats.replica == self.replica
                        && s.stats.mono_ns >= self.spawned_ns
                        && s.stats.name() == self.name
                })
                .max_by_key(|s| s.stats.mono_ns)
        })
    }

    /// Notes the pid the current process's stats carry.
    fn note_stats_pid(&mut self, pid: u32) {
        if let Some(inc) = self.incarnations.last_mut() {
            inc.stats_pid = pid;
        }
    }

    /// Whether the current process is up by its `ready` rule (stats are judged by the
    /// caller).
    fn up_without_stats(&self) -> bool {
        match self.ready {
            Ready::Stats => false,
            Ready::Services => {
                let existing = service_names();
                self.publishes.iter().all(|s| existing.contains(s))
            }
            Ready::Started => self
                .incarnations
                .last()
                .is_some_and(|inc| inc.started.elapsed() >= STARTED_GRACE),
        }
    }
}

/// The folder of this executable, where the stage programs and shipped nodes are.
fn bin_dir() -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe().context("locate the depthflow executable")?;
    Ok(exe
        .parent()
        .ok_or_else(|| anyhow!("executable has no folder"))?
        .to_path_buf())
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
    manifest.nodes.extend(opts.node_specs.iter().cloned());
    manifest
        .check()
        .context("manifest with the nodes added in code")?;
    manifest.check_reads()?;
    // Every stage's table, before any process starts: a typo fails here, naming the key.
    crate::configs::check_manifest(&manifest)?;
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
        .filter(|s| s.name == StageId::Ingest.name())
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
        if command.is_none() {
            // Found now, not at the first start: a missing program is an error before
            // anything runs.
            stage_program(stage)?;
        }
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
            let launch = match &command {
                Some(c) => Launch::Command(c.clone()),
                None => Launch::Own(stage),
            };
            procs.push(Proc {
                ready: spec.ready.unwrap_or(Ready::Stats),
                ..Proc::new(stage, Role::Stage, stage.name(), args, launch, &manifest)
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
            env: n.env.clone(),
            ready: n.ready(),
            publishes: n
                .publishes
                .iter()
                .map(|p| format!("{prefix}/{p}"))
                .collect(),
            restart_mode: n.restart.unwrap_or(manifest.restart.mode),
            required: n.required,
            ..Proc::new(
                StageId::External,
                Role::Node,
                &n.name,
                args,
                Launch::Command(n.command.clone()),
                &manifest,
            )
        });
    }

    add_nodes(&mut procs, &manifest, opts, &base_args)?;
    let stage_names: Vec<String> = manifest.stages.iter().map(|s| s.name.clone()).collect();

    let ready_timeout = opts.ready_timeout.unwrap_or(Duration::from_secs(60));
    let watchdog = manifest.watchdog.timeout();
    let policy = manifest.restart.clone();
    let mut g = Graph {
        procs,
        book: StatsBook::default(),
        e2e: LatencyHistogram::new(),
        hops: BTreeMap::new(),
        sequences: SequenceSet::default(),
        failures: Vec::new(),
        sink_frames: 0,
        up_at: None,
        launched: Instant::now(),
        resources: Vec::new(),
        last_sample: None,
        cpu_base: BTreeMap::new(),
        stage_names,
    };
    let run = run_graph(
        &mut g,
        &node,
        &stats_sub,
        &mut metrics,
        &prefix,
        &source,
        last,
        last_edge,
        &manifest,
        opts,
        ready_timeout,
        watchdog,
        &policy,
    );
    let wall_s = g.up_at.map_or(0.0, |t| t.elapsed().as_secs_f64());
    // Fresh stats before stopping, then stop upstream first.
    std::thread::sleep(Duration::from_millis(50));
    g.book.drain(&stats_sub);
    if opts.sample_every.is_some() {
        g.sample_resources();
    }
    let unclean = stop_all(&mut g.procs);
    g.book.drain(&stats_sub);
    // A process that died without its node's clean-up (SIGKILL, the watchdog) leaves that
    // node's files; a restarted stage removes the ones it finds at start-up, but the last
    // death of a run has no successor to do it.
    let _ = node.blocking_cleanup_dead_nodes(Duration::from_millis(500));
    if let Err(e) = run {
        g.failures.push(format!("{e:#}"));
    }
    g.failures.extend(unclean);
    let summary = g.summary(wall_s, opts.with_resources);
    if let Some(path) = &opts.summary_json {
        let text = serde_json::to_string_pretty(&summary)?;
        std::fs::write(path, text + "\n").with_context(|| format!("write {}", path.display()))?;
    }
    if !summary.failures.is_empty() {
        summary.print();
        bail!("{}", summary.failures.join("; "));
    }
    Ok(summary)
}

/// The launcher's view of a running graph.
struct Graph {
    procs: Vec<Proc>,
    book: StatsBook,
    e2e: LatencyHistogram,
    /// Processing time per (stage, replica) from the hop stamps of the frames at the sink:
    /// it spans every process a replica ran in.
    hops: BTreeMap<(u16, u16), LatencyHistogram>,
    sequences: SequenceSet,
    failures: Vec<String>,
    sink_frames: u64,
    /// When every stage was ready and the source was let go.
    up_at: Option<Instant>,
    launched: Instant,
    resources: Vec<crate::soak::ResourceSample>,
    last_sample: Option<Instant>,
    /// Each process's CPU time (ns) when the frames started.
    cpu_base: BTreeMap<u32, u64>,
    /// The manifest's stages by name: a swapped-in stage's stats may carry any id.
    stage_names: Vec<String>,
}

impl Graph {
    fn summary(&self, wall_s: f64, with_resources: bool) -> Summary {
        let t0 = self.up_at.unwrap_or(self.launched);
        let secs = |t: Instant| {
            let d = if t >= t0 {
                t.duration_since(t0).as_secs_f64()
            } else {
                -t0.duration_since(t).as_secs_f64()
            };
            (d * 1000.0).round() / 1000.0
        };
        let merged = |p: &Proc| {
            let list: Vec<(Option<StageStats>, Incarnation)> = p
                .incarnations
                .iter()
                .map(|inc| {
                    let last = self
                        .book
                        .by_pid
                        .get(&inc.stats_pid)
                        .or_else(|| self.book.by_pid.get(&inc.pid))
                        .map(|s| s.stats);
                    let c = last.unwrap_or_default();
                    let end = inc.end.clone().unwrap_or_else(|| "running".into());
                    (
                        last,
                        Incarnation {
                            pid: inc.pid,
                            frames_in: c.frames_in,
                            frames_out: c.frames_out,
                            dropped: c.dropped,
                            rejected: c.rejected,
                            started_s: secs(inc.started),
                            ready_s: inc.ready.map(secs),
                            end,
                            ended_at_sequence: inc.ended_at_sequence,
                            replaced_in_ms: inc
                                .replaced_in
                                .map(|d| (d.as_secs_f64() * 1e6).round() / 1e3),
                        },
                    )
                })
                .collect();
            let hops = self
                .hops
                .get(&(p.stage as u16, p.replica))
                .map(|h| h.summary());
            StageSummary::merge(&list, hops.as_ref(), with_resources, &self.cpu_base)
        };
        let mut stages: Vec<StageSummary> = self
            .procs
            .iter()
            .filter(|p| p.role != Role::Node)
            .filter_map(merged)
            .collect();
        stages.sort_by_key(|s| s.order_key());
        let nodes: Vec<NodeSummary> = self
            .procs
            .iter()
            .filter(|p| p.role == Role::Node)
            .map(|p| NodeSummary {
                name: p.name.clone(),
                pid: p.pid,
                restarts: p.restarts,
                ended: p.ended.clone(),
                stats: merged(p),
            })
            .collect();
        let frames = self.sink_frames;
        Summary {
            frames,
            wall_s: (wall_s * 1000.0).round() / 1000.0,
            fps: with_resources
                .then(|| ((frames as f64 / wall_s.max(1e-9)) * 100.0).round() / 100.0),
            cpu_ms_per_frame: with_resources.then(|| {
                let ms: f64 = stages
                    .iter()
                    // The stages only: a node's (a bridge's) work is no frame's cost.
                    .filter(|s| StageId::from_name(&s.name).is_some_and(|i| i != StageId::External))
                    .filter_map(|s| s.cpu_ms_per_frame)
                    .sum();
                (ms * 1000.0).round() / 1000.0
            }),
            stages,
            nodes,
            end_to_end_ms: LatencyMs::from(&self.e2e.summary()),
            sequences: self.sequences.summary(),
            failures: self.failures.clone(),
            resources: (!self.resources.is_empty()).then(|| self.resources.clone()),
        }
    }

    /// One resource sample of every live stage process.
    fn sample_resources(&mut self) {
        let t0 = self.up_at.unwrap_or(self.launched);
        let t_s = (t0.elapsed().as_secs_f64() * 10.0).round() / 10.0;
        for p in &self.procs {
            if p.child.is_none() {
                continue;
            }
            if let Some(r) = crate::soak::ResourceSample::read(t_s, &p.name, p.replica, p.pid) {
                self.resources.push(r);
            }
        }
        self.last_sample = Some(Instant::now());
    }

    /// The sequence the source's next frame will have: where its current process started
    /// plus what it has published.
    fn source_next_sequence(&self) -> u64 {
        let Some(p) = self
            .procs
            .iter()
            .find(|p| p.role == Role::Stage && p.stage == StageId::Ingest)
        else {
            return 0;
        };
        p.incarnations
            .iter()
            .map(|inc| {
                inc.first_sequence
                    + self
                        .book
                        .by_pid
                        .get(&inc.stats_pid)
                        .map_or(0, |s| s.stats.frames_out)
            })
            .max()
            .unwrap_or(0)
    }
}

#[allow(clippy::too_many_arguments)]
fn run_graph(
    g: &mut Graph,
    node: &iceoryx2::prelude::Node<iceoryx2::prelude::ipc::Service>,
    stats_sub: &StatsSubscriber,
    metrics: &mut Option<crate::observe::MetricsServer>,
    prefix: &str,
    source: &str,
    last: StageId,
    last_edge: Edge,
    manifest: &Manifest,
    opts: &UpOptions,
    ready_timeout: Duration,
    watchdog: Option<Duration>,
    policy: &RestartPolicy,
) -> anyhow::Result<()> {
    for i in 0..g.procs.len() {
        g.procs[i].spawn()?;
        wait_ready(&mut g.procs[i], stats_sub, &mut g.book, ready_timeout)?;
    }
    let sink = outputs::Sink::open(
        node,
        prefix,
        last_edge,
        manifest.qos(last_edge),
        opts.out.clone(),
        opts.print_detections,
    )?;
    depthflow_runtime::open_start_gate(node, prefix)?;
    // A restarted source must not wait for a start event that was sent long ago.
    for p in g.procs.iter_mut() {
        p.args.wait_start = false;
    }
    tracing::info!(
        "graph up: {} processes ({} nodes), source {source}, last stage {}",
        g.procs.len(),
        g.procs.iter().filter(|p| p.role != Role::Stage).count(),
        last.name()
    );
    g.up_at = Some(Instant::now());
    // Each process's CPU time when the frames start: startup (a model's loading) is no
    // frame's cost.
    g.book.drain(stats_sub);
    g.cpu_base = g
        .book
        .by_pid
        .iter()
        .map(|(pid, s)| (*pid, s.stats.cpu_ns))
        .collect();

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
    let mut failure: Option<anyhow::Error> = None;
    let mut last_progress = Instant::now();
    let mut last_count = 0u64;

    // Ctrl-C (or SIGTERM) drains: the source ends its stream, the frames already sent run
    // through, then the stages stop. A second one stops at once.
    let mut draining: Option<Instant> = None;
    let mut signals = depthflow_runtime::termination_count();
    let run = loop {
        let run = waitset.wait_and_process(|id| {
            let mut step = || -> anyhow::Result<bool> {
                if id.has_event_from(&sink_guard) || id.has_event_from(&tick) {
                    while let Some(ev) = sink.poll()? {
                        if let SinkEvent::Frame { frame } = ev {
                            g.note_frame(&frame);
                        }
                    }
                    g.sink_frames = sink.frames();
                }
                if !id.has_event_from(&tick) {
                    return Ok(true);
                }
                g.book.drain(stats_sub);
                if let Some(m) = metrics.as_mut() {
                    m.update(g.book.latest.values().copied().collect(), &g.e2e);
                }
                supervise(g, policy, watchdog, ready_timeout)?;
                if let Some(every) = opts.sample_every
                    && g.last_sample.is_none_or(|t| t.elapsed() >= every)
                {
                    g.sample_resources();
                }
                if let Some(d) = opts.run_for
                    && draining.is_none()
                    && g.up_at.is_some_and(|t| t.elapsed() >= d)
                {
                    tracing::info!("ran for {d:?}: draining the frames in flight, then stopping");
                    depthflow_runtime::send_end_of_stream(node, prefix)?;
                    draining = Some(Instant::now());
                    last_progress = Instant::now();
                }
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
                let ingest = ingest_stats(&g.book.latest);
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
                    // Losses of the stages only (by name: a swapped-in stage may publish
                    // under any id): a node's (the bridge's latest-wins drops) are no
                    // frames missing from the graph.
                    let lost: u64 = g
                        .book
                        .latest
                        .iter()
                        .filter(|(k, _)| {
                            k.0 != StageId::Ingest as u16 && g.stage_names.contains(&k.2)
                        })
                        .map(|(_, s)| s.rejected + s.dropped)
                        .sum::<u64>()
                        + sink.dropped()
                        + sink.rejected();
                    // Sequences go on across a restarted source: the next one is the count.
                    let sent = g.source_next_sequence();
                    if done + lost >= sent {
                        return Ok(false);
                    }
                    // The last frame arrived and nothing else for a moment: what is still
                    // missing was lost with a killed process (each edge delivers in order;
                    // the moment is for replicas, which may deliver out of order).
                    if g.sequences.highest().is_some_and(|h| h + 1 >= sent)
                        && last_progress.elapsed() > Duration::from_millis(500)
                    {
                        return Ok(false);
                    }
                    // Frames inside a killed process are lost without a count; after a restart
                    // the graph cannot drain to the last frame, so give up waiting sooner.
                    let restarted = g.procs.iter().any(|p| p.incarnations.len() > 1);
                    let patience = if draining.is_some() || restarted {
                        Duration::from_secs(3)
                    } else {
                        Duration::from_secs(30)
                    };
                    if last_progress.elapsed() > patience {
                        tracing::warn!(
                            "source finished but the graph made no progress for {patience:?}; \
                             stopping ({done} of {sent} frames arrived)"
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
        if let Err(e) = depthflow_runtime::send_end_of_stream(node, prefix) {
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
    while let Ok(Some(ev)) = sink.poll() {
        if let SinkEvent::Frame { frame } = ev {
            g.note_frame(&frame);
        }
    }
    g.sink_frames = sink.frames();
    if let Some(e) = failure {
        return Err(e);
    }
    run.map_err(|e| anyhow!("waitset: {e:?}"))?;
    Ok(())
}

impl Graph {
    /// A frame that reached the graph's end: its sequence, end-to-end time and the hops.
    fn note_frame(&mut self, f: &FrameHeader) {
        if f.capture_mono_ns > 0 {
            self.e2e.record(mono_ns().saturating_sub(f.capture_mono_ns));
        }
        self.sequences.insert(f.sequence);
        for h in f.hops() {
            self.hops
                .entry((h.stage, h.replica))
                .or_default()
                .record(h.sent_ns.saturating_sub(h.received_ns));
        }
    }
}

/// The newest stats per (stage id, replica, name): nodes beside the stages share the
/// `External` id and replica 0, their names tell them apart.
type Latest = BTreeMap<(u16, u16, String), StageStats>;

fn ingest_stats(latest: &Latest) -> Option<&StageStats> {
    latest
        .iter()
        .find(|(k, _)| k.0 == StageId::Ingest as u16 && k.1 == 0)
        .map(|(_, s)| s)
}

/// Appends the nodes a run asks for (`--zenoh`, `--foxglove`, a manifest's `[zenoh]`) to
/// the processes, after the stages: they start once the graph is up, stop after it, and are
/// restarted by the same policy.
fn add_nodes(
    procs: &mut Vec<Proc>,
    manifest: &Manifest,
    opts: &UpOptions,
    base: &StageArgs,
) -> anyhow::Result<()> {
    for node in crate::nodes::extra_nodes(manifest, &opts.nodes)? {
        let mut argv = vec![
            node.program.display().to_string(),
            "--prefix".into(),
            base.prefix.clone(),
            "--qos-in".into(),
            manifest.pipeline.qos.to_string(),
            "--stats-interval-ms".into(),
            manifest.pipeline.stats_interval_ms.to_string(),
        ];
        if let Some(c) = &base.iceoryx2_config {
            argv.push("--iceoryx2-config".into());
            argv.push(c.display().to_string());
        }
        argv.extend(node.args);
        let args = StageArgs {
            name: Some(node.name.to_string()),
            qos_in: manifest.pipeline.qos,
            ..base.clone()
        };
        procs.push(Proc::new(
            StageId::External,
            Role::Bridge,
            node.name,
            args,
            Launch::Argv(argv),
            manifest,
        ));
    }
    Ok(())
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

type StatsSubscriber =
    iceoryx2::port::subscriber::Subscriber<iceoryx2::prelude::ipc::Service, StageStats, ()>;

/// A process's newest stats sample, when it came, and how much its upstream stage had
/// published by then (all processes; the watchdog's "input waits").
struct Seen {
    stats: StageStats,
    at: Instant,
    upstream_out: u64,
}

/// Every stats sample the launcher has seen: the newest per (stage, replica) and per process.
#[derive(Default)]
struct StatsBook {
    latest: Latest,
    by_pid: BTreeMap<u32, Seen>,
}

impl StatsBook {
    fn drain(&mut self, sub: &StatsSubscriber) {
        while let Ok(Some(sample)) = sub.receive() {
            let s = *sample.payload();
            if s.validate().is_err() {
                continue;
            }
            let key = (s.stage, s.replica, s.name());
            // A restarted replica starts its counters again; keep the newest process's sample.
            match self.latest.get(&key) {
                Some(old) if old.pid == s.pid && old.mono_ns > s.mono_ns => {}
                _ => {
                    self.latest.insert(key, s);
                }
            }
            if self
                .by_pid
                .get(&s.pid)
                .is_some_and(|o| o.stats.mono_ns > s.mono_ns)
            {
                continue;
            }
            let upstream_out = self.upstream_out(s.stage);
            self.by_pid.insert(
                s.pid,
                Seen {
                    stats: s,
                    at: Instant::now(),
                    upstream_out,
                },
            );
        }
    }

    /// Frames the stage before `stage` has published, over all its processes.
    fn upstream_out(&self, stage: u16) -> u64 {
        self.by_pid
            .values()
            .filter(|s| s.stats.stage + 1 == stage)
            .map(|s| s.stats.frames_out)
            .sum()
    }

    /// True if a process of the stage before `stage` is waiting on its output (blocked).
    fn upstream_blocked(&self, stage: u16) -> bool {
        self.latest
            .values()
            .any(|s| s.stage + 1 == stage && s.state == STATE_BLOCKED)
    }
}

fn wait_ready(
    p: &mut Proc,
    stats: &StatsSubscriber,
    book: &mut StatsBook,
    timeout: Duration,
) -> anyhow::Result<()> {
    let start = Instant::now();
    let what = if p.role == Role::Node {
        format!("node {}", p.name)
    } else {
        format!("{} replica {}", p.name, p.replica)
    };
    loop {
        book.drain(stats);
        let ready = match p.seen(book) {
            Some(s)
                if p.ready == Ready::Stats
                    && s.stats.state >= STATE_RUNNING
                    && s.stats.state != STATE_STOPPED =>
            {
                let (at, pid) = (s.at, s.stats.pid);
                p.note_stats_pid(pid);
                Some(at)
            }
            _ if p.up_without_stats() => Some(Instant::now()),
            _ => None,
        };
        if let Some(child) = p.child.as_mut()
            && let Ok(Some(status)) = child.try_wait()
        {
            if let Some(inc) = p.incarnations.last_mut() {
                inc.end = Some(format!("exited during start-up ({status})"));
            }
            p.child = None;
            bail!("{what} exited during start-up ({status})");
        }
        if let Some(at) = ready {
            if let Some(inc) = p.incarnations.last_mut() {
                inc.ready = Some(at);
            }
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

/// Restarts stages and nodes that exited unexpectedly, with exponential backoff; kills hung
/// ones (the watchdog); notes when a replacement is ready. A `[[node]]` that finished (exit
/// 0 when only failures are restarted) is left alone; one the policy gives up on stops the
/// graph unless it is not `required`.
fn supervise(
    g: &mut Graph,
    policy: &RestartPolicy,
    watchdog: Option<Duration>,
    ready_timeout: Duration,
) -> anyhow::Result<()> {
    if termination_requested() {
        // Stopping: an exit now is not restarted (a signal sent to every process, e.g.
        // systemd's KillMode=control-group, ends the stages too, and that is expected).
        return Ok(());
    }
    let now = Instant::now();
    let sink_highest = g.sequences.highest();
    let source_next = g.source_next_sequence();
    for p in g.procs.iter_mut() {
        // A replacement reporting running: the time it took since its predecessor's end.
        let n = p.incarnations.len();
        let ready_at = if n == 0 || p.incarnations[n - 1].ready.is_some() || p.child.is_none() {
            None
        } else if p.ready == Ready::Stats {
            match p.seen(&g.book) {
                Some(s) if s.stats.state >= STATE_RUNNING && s.stats.state != STATE_STOPPED => {
                    let (at, pid) = (s.at, s.stats.pid);
                    p.note_stats_pid(pid);
                    Some(at)
                }
                _ => None,
            }
        } else {
            p.up_without_stats().then(Instant::now)
        };
        if let Some(at) = ready_at {
            p.incarnations[n - 1].ready = Some(at);
            if n > 1
                && let Some(noticed) = p.incarnations[n - 2].noticed
            {
                p.incarnations[n - 2].replaced_in = Some(at.saturating_duration_since(noticed));
            }
        }
        if let Some(at) = p.restart_at {
            if now >= at {
                p.restart_at = None;
                p.restarts += 1;
                if p.role == Role::Stage && p.stage == StageId::Ingest {
                    // Go on after the last sequence (and, for a recording, frame) the dead
                    // source published: numbers already used may still be in flight, and a
                    // replay from the start would send frames twice. A source reports its
                    // count after every frame; the one it may have sent after its last report
                    // (killed in between) is skipped, so no number is used twice. The
                    // source finds it in its configuration (IngestConfig::first_sequence).
                    let first = (source_next + 1).max(sink_highest.map_or(0, |h| h + 1));
                    p.set_config("first_sequence", toml::Value::Integer(first as i64))?;
                    p.first_sequence = first;
                }
                tracing::warn!(
                    stage = p.name,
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
            // Running. The watchdog: a process that has reported running and then gives no
            // sign of life (stats; a stage waiting on its output reports `blocked`) for the
            // timeout while its input waits (the upstream published since, or waits on its
            // output, or it is the source) is hung: killed, and restarted as a failure.
            // A process that publishes no stats (`ready` by its services or its start)
            // gives the watchdog nothing to judge by.
            let Some(timeout) = watchdog.filter(|_| p.ready == Ready::Stats) else {
                continue;
            };
            let Some(inc) = p.incarnations.last() else {
                continue;
            };
            let hung = match p.seen(&g.book) {
                Some(seen) if inc.ready.is_some() => {
                    let silent = now.saturating_duration_since(seen.at);
                    let stage = p.stage as u16;
                    let waits = p.stage == StageId::Ingest
                        || g.book.upstream_blocked(stage)
                        || g.book.upstream_out(stage) > seen.upstream_out;
                    (silent > timeout && waits && seen.stats.state != STATE_FINISHED).then(|| {
                        format!(
                            "watchdog: no sign of life for {:.1} s while its input waited",
                            silent.as_secs_f64()
                        )
                    })
                }
                // Never reported running: start-up hangs.
                _ if now.saturating_duration_since(inc.started) > ready_timeout => Some(format!(
                    "watchdog: not ready {:.0} s after its start",
                    ready_timeout.as_secs_f64()
                )),
                _ => None,
            };
            if let Some(reason) = hung {
                tracing::warn!(
                    stage = p.name,
                    replica = p.replica,
                    pid = p.pid,
                    "{reason}; killing it"
                );
                // The whole process group (each child leads its own): a wrapper (`sh -c`)
                // takes what it started with it.
                // SAFETY: kill(2) on the process group of a child we own; SIGKILL also ends a
                // stopped process.
                unsafe { libc::kill(-(p.pid as i32), libc::SIGKILL) };
                p.kill_reason = Some(reason);
            }
            continue;
        };
        p.child = None;
        let end = match p.kill_reason.take() {
            Some(r) => r,
            None => format!("exited ({status})"),
        };
        if let Some(inc) = p.incarnations.last_mut() {
            inc.end = Some(end.clone());
            inc.ended_at_sequence = sink_highest;
            inc.noticed = Some(now);
        }
        let watchdogged = end.starts_with("watchdog");
        let wanted = match p.restart_mode {
            RestartMode::Never => false,
            RestartMode::OnFailure => watchdogged || !status.success(),
            RestartMode::Always => true,
        };
        if p.role == Role::Node && !wanted && !watchdogged && status.success() {
            tracing::info!(node = %p.name, "finished ({status})");
            p.ended = Some(format!("finished ({status})"));
            continue;
        }
        if !wanted || p.restarts >= policy.max_restarts {
            let why = format!("{end}; restart policy gives up");
            if p.role == Role::Node && !p.required {
                tracing::error!(node = %p.name, "{why}; the graph goes on without it");
                p.ended = Some(why);
                continue;
            }
            if p.role == Role::Node {
                bail!("node {} {why}", p.name);
            }
            bail!("{} replica {} of {} {why}", p.name, p.replica, p.replicas);
        }
        tracing::warn!(
            stage = p.name,
            replica = p.replica,
            "{end}; restarting in {:?}",
            p.backoff
        );
        p.restart_at = Some(now + p.backoff);
        p.backoff = (p.backoff * 2).min(Duration::from_millis(policy.backoff_max_ms));
    }
    Ok(())
}

/// SIGTERM to every stage (and shipped node), upstream first, then (once they are gone, so
/// they have seen the last outputs) to every `[[node]]`; SIGKILL after 10 s. Returns what did
/// not stop cleanly (empty: every stage exited with status 0, every `[[node]]` with 0 or by
/// the SIGTERM it was sent).
fn stop_all(procs: &mut [Proc]) -> Vec<String> {
    let (nodes, stages): (Vec<&mut Proc>, Vec<&mut Proc>) =
        procs.iter_mut().partition(|p| p.role == Role::Node);
    let mut unclean = stop_group(stages);
    unclean.extend(stop_group(nodes));
    unclean
}

fn stop_group(mut procs: Vec<&mut Proc>) -> Vec<String> {
    let mut unclean = Vec::new();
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
        let node = p.role == Role::Node;
        let Some(child) = p.child.as_mut() else {
            continue;
        };
        let end = loop {
            match child.try_wait() {
                Ok(Some(status)) if status.success() => break "stopped".to_string(),
                Ok(Some(status)) if node && status.signal() == Some(libc::SIGTERM) => {
                    break "stopped".to_string();
                }
                Ok(Some(status)) => {
                    let msg = format!("exited with {status} at the stop");
                    tracing::warn!(stage = p.name, replica = p.replica, "{msg}");
                    unclean.push(format!("{} replica {} {msg}", p.name, p.replica));
                    break msg;
                }
                Ok(None) if Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(10))
                }
                _ => {
                    tracing::warn!(stage = p.name, "did not stop; killing");
                    // SAFETY: as above.
                    unsafe { libc::kill(-(child.id() as i32), libc::SIGKILL) };
                    let _ = child.kill();
                    let _ = child.wait();
                    unclean.push(format!(
                        "{} replica {} did not stop within 10 s (killed)",
                        p.name, p.replica
                    ));
                    break "killed at the stop".to_string();
                }
            }
        };
        if let Some(inc) = p.incarnations.last_mut()
            && inc.end.is_none()
        {
            inc.end = Some(end);
        }
        p.child = None;
    }
    unclean
}
