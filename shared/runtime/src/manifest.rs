//! Pipeline manifests (`deploy/pipelines/*.toml`): which stages run, how many replicas, their
//! configuration, the QoS of each edge, the restart policy, and the nodes (`[[node]]`: any
//! other program, in any language, supervised beside the stages).

use anyhow::{Context, anyhow};
use depthflow_contract::{Edge, Qos, StageId};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    pub pipeline: PipelineSection,
    #[serde(default)]
    pub restart: RestartPolicy,
    /// QoS per edge name (`raw_depth = "latest"`); edges not named use `pipeline.qos`.
    #[serde(default)]
    pub edges: BTreeMap<String, Qos>,
    #[serde(rename = "stage", default)]
    pub stages: Vec<StageSpec>,
    /// Programs beside the line of stages (trackers, loggers, bridges, viewers): they read
    /// any edge, may publish services of their own, and are supervised like the stages.
    #[serde(rename = "node", default)]
    pub nodes: Vec<NodeSpec>,
    /// The manifest's folder (`{manifest_dir}` in commands); the working directory when the
    /// manifest was not read from a file.
    #[serde(skip)]
    pub dir: PathBuf,
    #[serde(default)]
    pub watchdog: WatchdogPolicy,
    /// `[zenoh]`: republish edges on Zenoh (the `depthflow-zenoh` node; `--zenoh` overrides).
    #[serde(default)]
    pub zenoh: Option<ZenohSection>,
    /// `[ros2]`: the ROS 2 bridge node's table (topics, QoS, frame id; see the README's
    /// "ROS 2"), checked by the launcher before anything starts (`--ros2` starts the node).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ros2: Option<toml::Table>,
}

/// The launcher's watchdog: a stage process that has reported running and then gives no
/// sign of life (its stats; a stage waiting on its output reports `blocked`) for
/// `timeout_ms` while frames wait for it (SIGSTOP, a deadlock, an endless loop) is taken for
/// hung: killed and restarted under the restart policy, as a failure. 0 turns it off.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WatchdogPolicy {
    pub timeout_ms: u64,
}

impl Default for WatchdogPolicy {
    fn default() -> Self {
        Self { timeout_ms: 10_000 }
    }
}

impl WatchdogPolicy {
    pub fn timeout(&self) -> Option<std::time::Duration> {
        (self.timeout_ms > 0).then(|| std::time::Duration::from_millis(self.timeout_ms))
    }
}

/// A manifest's `[zenoh]` table: `listen`, `connect` (endpoint lists), `mode`
/// (`peer`, `client`, `router`), `multicast`, `config` (a Zenoh JSON5 file, relative to the
/// manifest) and `edges` (default `["detections", "stats"]`).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ZenohSection {
    #[serde(default)]
    pub listen: Vec<String>,
    #[serde(default)]
    pub connect: Vec<String>,
    #[serde(default)]
    pub mode: Option<String>,
    #[serde(default)]
    pub multicast: bool,
    #[serde(default)]
    pub config: Option<PathBuf>,
    #[serde(default)]
    pub edges: Option<Vec<String>>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PipelineSection {
    #[serde(default = "default_name")]
    pub name: String,
    /// Service name prefix; two pipelines need different prefixes.
    #[serde(default = "default_prefix")]
    pub prefix: String,
    /// Default source spec (overridden by `--source`).
    #[serde(default)]
    pub source: Option<String>,
    #[serde(default)]
    pub qos: Qos,
    /// iceoryx2 config file, relative to the manifest.
    #[serde(default)]
    pub iceoryx2_config: Option<PathBuf>,
    /// Trained model file (descriptor, reduce, classify), relative to the manifest.
    #[serde(default)]
    pub model: Option<PathBuf>,
    #[serde(default = "default_stats_ms")]
    pub stats_interval_ms: u64,
}

fn default_name() -> String {
    "default".into()
}
fn default_prefix() -> String {
    "depthflow".into()
}
fn default_stats_ms() -> u64 {
    1000
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum RestartMode {
    Never,
    #[default]
    OnFailure,
    Always,
}

/// Supervision: a stage that exits unexpectedly is restarted after `backoff_ms`, doubling up
/// to `backoff_max_ms`, at most `max_restarts` times within the run.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RestartPolicy {
    pub mode: RestartMode,
    pub max_restarts: u32,
    pub backoff_ms: u64,
    pub backoff_max_ms: u64,
}

impl Default for RestartPolicy {
    fn default() -> Self {
        Self {
            mode: RestartMode::OnFailure,
            max_restarts: 5,
            backoff_ms: 200,
            backoff_max_ms: 5000,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StageSpec {
    /// One of the six stage names.
    pub name: String,
    /// Program to run; default `depthflow-<name>` beside the `depthflow` binary. Any process
    /// that speaks the contract can stand here (a Python script, another build); it gets
    /// what every process of the graph gets (see [`NodeSpec::command`]).
    #[serde(default)]
    pub command: Option<Vec<String>>,
    #[serde(default = "one")]
    pub replicas: u16,
    /// When the launcher takes the stage as started: `stats` (default: its first stats
    /// sample, which a stage publishes once it has opened its edges) or `started`.
    #[serde(default)]
    pub ready: Option<Ready>,
    /// Stage configuration, handed to the process as TOML.
    #[serde(default)]
    pub config: toml::Table,
}

/// When the launcher takes a process as up, before it starts the next one and, once all are
/// up, opens the source's start gate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Ready {
    /// Its first stats sample in state running (processes built on `shared/runtime`, and
    /// any process that publishes the contract's `StageStats` with its pid).
    Stats,
    /// Every service it `publishes` exists.
    Services,
    /// Still running [`STARTED_GRACE`] after it was started (a program that says nothing).
    Started,
}

/// How long a `ready = "started"` process must stay up to count as started.
pub const STARTED_GRACE: std::time::Duration = std::time::Duration::from_millis(500);

/// A program supervised beside the stages.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NodeSpec {
    /// Unique among the nodes, not a stage name; its stats (if it publishes any) carry it.
    pub name: String,
    /// Program and arguments. Every process of the graph gets its arguments as one JSON
    /// object in `DEPTHFLOW_STAGE_ARGS` (the runtime's `StageArgs`: prefix, replica,
    /// replicas, qos_in, qos_out, config as TOML, stats_interval_ms, iceoryx2_config, ...),
    /// the common ones also as `DEPTHFLOW_PREFIX`, `DEPTHFLOW_ICEORYX2_CONFIG`,
    /// `DEPTHFLOW_STATS_INTERVAL_MS`, `DEPTHFLOW_CONFIG` and `DEPTHFLOW_NODE_NAME`. In the
    /// command, `{prefix}`, `{name}`, `{replica}`, `{replicas}`, `{config}`,
    /// `{stage_args}`, `{stats_interval_ms}`, `{iceoryx2_config}`, `{manifest_dir}` and
    /// `{bin_dir}` (the folder of the `depthflow` program) are replaced; `{{` and `}}` are
    /// braces.
    pub command: Vec<String>,
    /// Edges (or other nodes' services) it reads; each must be produced by the graph.
    #[serde(default)]
    pub reads: Vec<String>,
    /// Services of its own, `<prefix>/<name>` (not edge names).
    #[serde(default)]
    pub publishes: Vec<String>,
    /// Default: `services` when it publishes any, else `started`.
    #[serde(default)]
    pub ready: Option<Ready>,
    /// Overrides `[restart] mode` for this node (counts and backoff are the manifest's). A
    /// node that exits with status 0 under `on-failure` has finished: the graph goes on.
    #[serde(default)]
    pub restart: Option<RestartMode>,
    /// When the restart policy gives up on the node: true (default) stops the graph with an
    /// error, as for a stage; false logs it and the graph goes on.
    #[serde(default = "yes")]
    pub required: bool,
    /// Extra environment variables.
    #[serde(default)]
    pub env: BTreeMap<String, String>,
    /// Handed to the process as TOML.
    #[serde(default)]
    pub config: toml::Table,
}

fn yes() -> bool {
    true
}

impl NodeSpec {
    /// A node run by a program that lies beside `depthflow` (e.g. a bridge), built in code
    /// by a launcher flag: `{bin_dir}/<program> --stage-args {stage_args}`, ready once it
    /// publishes stats (programs built on `shared/runtime` do).
    pub fn builtin(name: &str, program: &str, config: toml::Table) -> NodeSpec {
        NodeSpec {
            name: name.into(),
            command: vec![
                format!("{{bin_dir}}/{program}"),
                "--stage-args".into(),
                "{stage_args}".into(),
            ],
            reads: vec![],
            publishes: vec![],
            ready: Some(Ready::Stats),
            restart: None,
            required: true,
            env: BTreeMap::new(),
            config,
        }
    }

    pub fn ready(&self) -> Ready {
        self.ready.unwrap_or(if self.publishes.is_empty() {
            Ready::Started
        } else {
            Ready::Services
        })
    }
}

/// Replaces the `{name}` placeholders of a command argument (see [`NodeSpec::command`]);
/// an unknown name or an unmatched brace is an error.
pub fn expand_placeholders(
    arg: &str,
    value: impl Fn(&str) -> Option<String>,
) -> anyhow::Result<String> {
    let mut out = String::with_capacity(arg.len());
    let mut rest = arg;
    while let Some(i) = rest.find(['{', '}']) {
        out.push_str(&rest[..i]);
        let tail = &rest[i..];
        if let Some(t) = tail.strip_prefix("{{") {
            out.push('{');
            rest = t;
        } else if let Some(t) = tail.strip_prefix("}}") {
            out.push('}');
            rest = t;
        } else if tail.starts_with('}') {
            return Err(anyhow!(
                "`{arg}`: unmatched `}}` (write `}}}}` for a brace)"
            ));
        } else {
            let end = tail
                .find('}')
                .ok_or_else(|| anyhow!("`{arg}`: unmatched `{{` (write `{{{{` for a brace)"))?;
            let key = &tail[1..end];
            let v = value(key).ok_or_else(|| {
                anyhow!(
                    "`{arg}`: unknown placeholder `{{{key}}}` (known: {})",
                    PLACEHOLDERS.join(", ")
                )
            })?;
            out.push_str(&v);
            rest = &tail[end + 1..];
        }
    }
    out.push_str(rest);
    Ok(out)
}

/// The placeholders a command may use.
pub const PLACEHOLDERS: [&str; 10] = [
    "prefix",
    "name",
    "replica",
    "replicas",
    "config",
    "stage_args",
    "stats_interval_ms",
    "iceoryx2_config",
    "manifest_dir",
    "bin_dir",
];

fn one() -> u16 {
    1
}

impl Manifest {
    pub fn load(path: &Path) -> anyhow::Result<Manifest> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("read {}", path.display()))?;
        let mut m: Manifest =
            toml::from_str(&text).with_context(|| format!("parse {}", path.display()))?;
        let base = path.parent().unwrap_or(Path::new("."));
        m.dir = if base.as_os_str().is_empty() {
            PathBuf::from(".")
        } else {
            base.to_path_buf()
        };
        if let Some(c) = &m.pipeline.iceoryx2_config {
            m.pipeline.iceoryx2_config = Some(base.join(c));
        }
        if let Some(c) = &m.pipeline.model {
            m.pipeline.model = Some(base.join(c));
        }
        if let Some(c) = m.zenoh.as_mut().and_then(|z| z.config.as_mut()) {
            *c = base.join(&*c);
        }
        m.check()
            .with_context(|| format!("manifest {}", path.display()))?;
        Ok(m)
    }

    pub fn parse(text: &str) -> anyhow::Result<Manifest> {
        let mut m: Manifest = toml::from_str(text)?;
        m.dir = PathBuf::from(".");
        m.check()?;
        Ok(m)
    }

    /// The graph must be a prefix of ingest → ... → classify, each stage once.
    pub fn check(&self) -> anyhow::Result<()> {
        if self.stages.is_empty() {
            return Err(anyhow!("no [[stage]]"));
        }
        for (i, s) in self.stages.iter().enumerate() {
            let id =
                StageId::from_name(&s.name).ok_or_else(|| anyhow!("unknown stage `{}`", s.name))?;
            if StageId::PIPELINE.get(i) != Some(&id) {
                return Err(anyhow!(
                    "stage {} is `{}`, expected `{}` (stages run in graph order)",
                    i + 1,
                    s.name,
                    StageId::PIPELINE.get(i).map(|s| s.name()).unwrap_or("none")
                ));
            }
            if s.replicas == 0 || s.replicas > 8 {
                return Err(anyhow!("stage `{}`: replicas must be 1..=8", s.name));
            }
        }
        if self.stages[0].replicas != 1 {
            return Err(anyhow!(
                "ingest cannot be replicated (it assigns the sequence)"
            ));
        }
        for k in self.edges.keys() {
            if Edge::from_name(k).is_none() {
                return Err(anyhow!("unknown edge `{k}` in [edges]"));
            }
        }
        let t = self.watchdog.timeout_ms;
        if t > 0 && t < 3 * self.pipeline.stats_interval_ms.max(10) {
            return Err(anyhow!(
                "[watchdog] timeout_ms {t} is shorter than three stats intervals ({} ms each): \
                 a healthy stage would be taken for hung",
                self.pipeline.stats_interval_ms
            ));
        }
        for s in &self.stages {
            if s.ready == Some(Ready::Services) {
                return Err(anyhow!(
                    "stage `{}`: ready = \"services\" is for nodes (a stage is ready on \"stats\" or \"started\")",
                    s.name
                ));
            }
        }
        self.check_nodes()
    }

    /// Names unique and unlike the stages', commands present, services well formed.
    fn check_nodes(&self) -> anyhow::Result<()> {
        let mut names = std::collections::BTreeSet::new();
        let mut services = std::collections::BTreeSet::new();
        for n in &self.nodes {
            let ok_name = |s: &str| {
                !s.is_empty()
                    && s.len() <= depthflow_contract::STAGE_NAME_LEN
                    && s.chars()
                        .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
            };
            if !ok_name(&n.name) {
                return Err(anyhow!(
                    "node `{}`: a name is 1-{} characters of A-Z a-z 0-9 _ -",
                    n.name,
                    depthflow_contract::STAGE_NAME_LEN
                ));
            }
            if StageId::from_name(&n.name).is_some() {
                return Err(anyhow!("node `{}`: the name is a stage's", n.name));
            }
            if !names.insert(n.name.as_str()) {
                return Err(anyhow!("node `{}` is named twice", n.name));
            }
            if n.command.is_empty() || n.command[0].trim().is_empty() {
                return Err(anyhow!("node `{}`: empty command", n.name));
            }
            for arg in &n.command {
                expand_placeholders(arg, |k| PLACEHOLDERS.contains(&k).then(String::new))
                    .with_context(|| format!("node `{}`: command", n.name))?;
            }
            for p in &n.publishes {
                let fragment = !p.is_empty()
                    && p.chars()
                        .all(|c| c.is_ascii_alphanumeric() || "_-./".contains(c));
                if !fragment || p.starts_with('/') {
                    return Err(anyhow!(
                        "node `{}`: publishes `{p}`: a service name under the prefix is A-Z a-z 0-9 _ - . /",
                        n.name
                    ));
                }
                if Edge::from_name(p).is_some() || p == "control" {
                    return Err(anyhow!(
                        "node `{}`: publishes `{p}`, a service of the graph (a node publishes services of its own)",
                        n.name
                    ));
                }
                if !services.insert(p.as_str()) {
                    return Err(anyhow!("service `{p}` is published by two nodes"));
                }
            }
            if n.ready == Some(Ready::Services) && n.publishes.is_empty() {
                return Err(anyhow!(
                    "node `{}`: ready = \"services\" needs the services it publishes",
                    n.name
                ));
            }
        }
        for n in &self.nodes {
            for r in &n.reads {
                if Edge::from_name(r).is_none() && !services.contains(r.as_str()) {
                    return Err(anyhow!(
                        "node `{}` reads `{r}`: not an edge ({}) nor a service a node publishes",
                        n.name,
                        Edge::ALL.map(|e| e.name()).join(", ")
                    ));
                }
            }
        }
        Ok(())
    }

    /// The edges the graph produces as it stands (after `--until`): the stages' outputs,
    /// ground truth and stats.
    pub fn produced_edges(&self) -> Vec<Edge> {
        let mut v: Vec<Edge> = self
            .stages
            .iter()
            .filter_map(|s| StageId::from_name(&s.name).and_then(|id| id.output()))
            .collect();
        v.extend([Edge::GroundTruth, Edge::Stats]);
        v
    }

    /// Every node's reads are produced: by the stages kept (after `--until`) or by a node.
    pub fn check_reads(&self) -> anyhow::Result<()> {
        let produced = self.produced_edges();
        for n in &self.nodes {
            for r in &n.reads {
                if let Some(e) = Edge::from_name(r)
                    && !produced.contains(&e)
                {
                    return Err(anyhow!(
                        "node `{}` reads `{r}`, which this graph does not produce (it ends at {})",
                        n.name,
                        self.last_stage().name()
                    ));
                }
            }
        }
        Ok(())
    }

    pub fn qos(&self, edge: Edge) -> Qos {
        self.edges
            .get(edge.name())
            .copied()
            .unwrap_or(self.pipeline.qos)
    }

    /// Keeps the stages up to and including `until`.
    pub fn truncate(&mut self, until: StageId) -> anyhow::Result<()> {
        let pos = self
            .stages
            .iter()
            .position(|s| s.name == until.name())
            .ok_or_else(|| anyhow!("stage `{}` is not in the manifest", until.name()))?;
        self.stages.truncate(pos + 1);
        Ok(())
    }

    pub fn last_stage(&self) -> StageId {
        self.stages
            .last()
            .and_then(|s| StageId::from_name(&s.name))
            .unwrap_or(StageId::Ingest)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TEXT: &str = r#"
[pipeline]
name = "t"
prefix = "x"
qos = "latest"
[edges]
raw_depth = "lossless"
[[stage]]
name = "ingest"
[[stage]]
name = "preprocess"
replicas = 2
[stage.config]
cutoff = 0.5
"#;

    #[test]
    fn parses_and_checks() {
        let m = Manifest::parse(TEXT).unwrap();
        assert_eq!(m.stages.len(), 2);
        assert_eq!(m.stages[1].replicas, 2);
        assert_eq!(m.qos(Edge::RawDepth), Qos::Lossless);
        assert_eq!(m.qos(Edge::CleanDepth), Qos::Latest);
        assert_eq!(
            m.stages[1].config.get("cutoff").and_then(|v| v.as_float()),
            Some(0.5)
        );
        assert_eq!(m.last_stage(), StageId::Preprocess);
    }

    #[test]
    fn rejects_out_of_order_and_unknown() {
        let bad = TEXT.replace("name = \"preprocess\"", "name = \"segment\"");
        assert!(Manifest::parse(&bad).is_err());
        let bad = TEXT.replace("raw_depth", "raw_dept");
        assert!(Manifest::parse(&bad).is_err());
        let bad = TEXT.replace(
            "[[stage]]\nname = \"ingest\"",
            "[[stage]]\nname = \"ingest\"\nreplicas = 2",
        );
        assert!(Manifest::parse(&bad).is_err());
    }

    const NODES: &str = r#"
[pipeline]
[[stage]]
name = "ingest"
[[stage]]
name = "preprocess"
command = ["python3", "{manifest_dir}/stage.py", "--prefix", "{prefix}"]
[[stage]]
name = "segment"
[[node]]
name = "tracker"
command = ["python3", "track.py"]
reads = ["segments"]
publishes = ["tracks"]
[node.config]
horizon = 5
[[node]]
name = "logger"
command = ["logger-bin", "--stage-args", "{stage_args}"]
reads = ["tracks", "raw_depth"]
ready = "stats"
restart = "always"
required = false
env = { RUST_LOG = "debug" }
"#;

    #[test]
    fn parses_nodes() {
        let m = Manifest::parse(NODES).unwrap();
        assert_eq!(m.nodes.len(), 2);
        let (t, l) = (&m.nodes[0], &m.nodes[1]);
        assert_eq!(
            t.ready(),
            Ready::Services,
            "publishes: ready on its services"
        );
        assert_eq!(l.ready(), Ready::Stats);
        assert_eq!((t.required, l.required), (true, false));
        assert_eq!(l.restart, Some(RestartMode::Always));
        assert_eq!(l.env["RUST_LOG"], "debug");
        assert_eq!(t.config["horizon"].as_integer(), Some(5));
        assert!(m.stages[1].command.is_some());
        m.check_reads().unwrap();
        let mut cut = m.clone();
        cut.truncate(StageId::Preprocess).unwrap();
        let e = cut.check_reads().unwrap_err().to_string();
        assert!(e.contains("tracker") && e.contains("segments"), "{e}");
    }

    #[test]
    fn rejects_bad_nodes() {
        let bad = |from: &str, to: &str| {
            let text = NODES.replacen(from, to, 1);
            assert_ne!(text, NODES, "{from}");
            Manifest::parse(&text).expect_err(to).to_string()
                + &Manifest::parse(&text)
                    .err()
                    .map(|e| format!("{e:#}"))
                    .unwrap_or_default()
        };
        assert!(bad("name = \"tracker\"", "name = \"segment\"").contains("stage's"));
        assert!(bad("name = \"logger\"", "name = \"tracker\"").contains("twice"));
        assert!(bad("reads = [\"segments\"]", "reads = [\"segmnts\"]").contains("segmnts"));
        assert!(bad("publishes = [\"tracks\"]", "publishes = [\"detections\"]").contains("own"));
        assert!(bad("\"{stage_args}\"", "\"{stage_arg}\"").contains("unknown placeholder"));
        assert!(bad("ready = \"stats\"", "ready = \"services\"").contains("needs the services"));
        assert!(bad("required = false", "requred = false").contains("requred"));
        assert!(
            bad(
                "[[stage]]\nname = \"segment\"",
                "[[stage]]\nname = \"segment\"\nready = \"services\""
            )
            .contains("for nodes")
        );
    }

    #[test]
    fn placeholders_expand() {
        let v = |k: &str| (k == "prefix").then(|| "p".to_string());
        assert_eq!(expand_placeholders("a{prefix}b", v).unwrap(), "apb");
        assert_eq!(expand_placeholders("{{x}} {prefix}", v).unwrap(), "{x} p");
        assert!(expand_placeholders("{nope}", v).is_err());
        assert!(expand_placeholders("{prefix", v).is_err());
        assert!(expand_placeholders("prefix}", v).is_err());
    }

    #[test]
    fn builtin_nodes_pass_the_checks() {
        let mut m = Manifest::parse(TEXT).unwrap();
        m.nodes.push(NodeSpec::builtin(
            "zenoh",
            "depthflow-zenoh",
            toml::Table::new(),
        ));
        m.check().unwrap();
        assert_eq!(m.nodes[0].ready(), Ready::Stats);
        assert_eq!(m.nodes[0].command[0], "{bin_dir}/depthflow-zenoh");
    }

    #[test]
    fn watchdog_defaults_parses_and_checks() {
        let m = Manifest::parse(TEXT).unwrap();
        assert_eq!(
            m.watchdog.timeout(),
            Some(std::time::Duration::from_secs(10))
        );
        let m = Manifest::parse(&format!("{TEXT}[watchdog]\ntimeout_ms = 0\n")).unwrap();
        assert_eq!(m.watchdog.timeout(), None);
        let m = Manifest::parse(&format!("{TEXT}[watchdog]\ntimeout_ms = 4000\n")).unwrap();
        assert_eq!(m.watchdog.timeout_ms, 4000);
        assert!(Manifest::parse(&format!("{TEXT}[watchdog]\ntimeout_ms = 1500\n")).is_err());
        assert!(Manifest::parse(&format!("{TEXT}[watchdog]\ntimeot_ms = 4000\n")).is_err());
    }
}
