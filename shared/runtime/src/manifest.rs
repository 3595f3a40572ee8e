//! Pipeline manifests (`deploy/pipelines/*.toml`): which stages run, how many replicas, their
//! configuration, the QoS of each edge and the restart policy.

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
    /// that speaks the contract can stand here (a Python script, another build).
    #[serde(default)]
    pub command: Option<Vec<String>>,
    #[serde(default = "one")]
    pub replicas: u16,
    /// Stage configuration, handed to the process as TOML.
    #[serde(default)]
    pub config: toml::Table,
}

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
        let m: Manifest = toml::from_str(text)?;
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
