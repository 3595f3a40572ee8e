use depthflow_contract::Qos;
use std::path::PathBuf;

/// Arguments every stage process takes. A user can start a stage by hand with these flags; the
/// launcher hands each process the whole struct as one JSON object (`--stage-args` for the
/// programs built on this runtime, `DEPTHFLOW_STAGE_ARGS` for every process), so a program in
/// any language reads the same fields.
#[derive(Debug, Clone, PartialEq, clap::Args, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StageArgs {
    /// Name in the stats (default: the stage's): a node's or a swapped-in stage's name.
    #[arg(long)]
    pub name: Option<String>,
    /// Service name prefix: two pipelines with different prefixes share nothing.
    #[arg(long, env = "DEPTHFLOW_PREFIX", default_value = "depthflow")]
    pub prefix: String,
    /// This process's replica index.
    #[arg(long, default_value_t = 0)]
    pub replica: u16,
    /// Number of replicas of this stage.
    #[arg(long, default_value_t = 1)]
    pub replicas: u16,
    /// QoS of the input edge(s): `lossless` or `latest`.
    #[arg(long, default_value_t = Qos::Lossless)]
    pub qos_in: Qos,
    /// QoS of the output edge: `lossless` or `latest`.
    #[arg(long, default_value_t = Qos::Lossless)]
    pub qos_out: Qos,
    /// Stage configuration as inline TOML (the manifest's `[stage.config]` table).
    #[arg(long, default_value = "")]
    pub config: String,
    /// Stage configuration file (TOML); `--config` entries override it.
    #[arg(long)]
    pub config_file: Option<PathBuf>,
    /// Stats publication period in milliseconds.
    #[arg(long, default_value_t = 1000)]
    pub stats_interval_ms: u64,
    /// iceoryx2 configuration file (`deploy/iceoryx2.toml`); the built-in defaults otherwise.
    #[arg(long, env = "DEPTHFLOW_ICEORYX2_CONFIG")]
    pub iceoryx2_config: Option<PathBuf>,
    /// Most downstream subscribers per edge (replicas of the next stage plus taps such as
    /// `echo`, `record` and the launcher).
    #[arg(long, default_value_t = 8)]
    pub max_subscribers: usize,
    /// Source stages only: publish nothing until the launcher's start event (so every
    /// downstream process is connected before the first frame).
    #[arg(long)]
    pub wait_start: bool,
}

impl Default for StageArgs {
    fn default() -> Self {
        Self {
            name: None,
            prefix: "depthflow".into(),
            replica: 0,
            replicas: 1,
            qos_in: Qos::Lossless,
            qos_out: Qos::Lossless,
            config: String::new(),
            config_file: None,
            stats_interval_ms: 1000,
            iceoryx2_config: None,
            max_subscribers: 8,
            wait_start: false,
        }
    }
}

/// The environment variable every process the launcher starts finds its [`StageArgs`] in.
pub const STAGE_ARGS_ENV: &str = "DEPTHFLOW_STAGE_ARGS";

impl StageArgs {
    /// The JSON form the launcher hands over.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("stage arguments serialise")
    }

    /// Reads the JSON form; unknown fields are errors.
    pub fn from_json(text: &str) -> anyhow::Result<StageArgs> {
        serde_json::from_str(text).map_err(|e| anyhow::anyhow!("stage arguments: {e}"))
    }

    /// The stage's typed configuration: file first, inline TOML on top, serde defaults for the
    /// rest. Unknown keys are an error, so a typo in a manifest does not pass silently.
    pub fn stage_config<T: serde::de::DeserializeOwned>(&self) -> anyhow::Result<T> {
        let mut table = toml::Table::new();
        if let Some(path) = &self.config_file {
            let text = std::fs::read_to_string(path)
                .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
            let t: toml::Table =
                toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
            table.extend(t);
        }
        if !self.config.trim().is_empty() {
            let t: toml::Table =
                toml::from_str(&self.config).map_err(|e| anyhow::anyhow!("--config: {e}"))?;
            table.extend(t);
        }
        toml::Value::Table(table)
            .try_into()
            .map_err(|e| anyhow::anyhow!("stage configuration: {e}"))
    }
}

/// A stage program's command line: the stage flags, or `--stage-args JSON` (what `depthflow
/// up` passes) standing for all of them.
#[derive(Debug, Clone, clap::Args)]
pub struct StageCli {
    #[command(flatten)]
    pub flags: StageArgs,
    /// Every stage argument as one JSON object (the fields of the flags above, snake_case),
    /// as `depthflow up` passes them; not combined with the other stage flags.
    #[arg(
        long,
        value_name = "JSON",
        conflicts_with_all = [
            "name", "replica", "replicas", "qos_in", "qos_out", "config", "config_file",
            "stats_interval_ms", "max_subscribers", "wait_start",
        ]
    )]
    pub stage_args: Option<String>,
}

impl StageCli {
    /// The stage's arguments: `--stage-args` if given, else the flags.
    pub fn resolve(&self) -> anyhow::Result<StageArgs> {
        match &self.stage_args {
            Some(json) => StageArgs::from_json(json),
            None => Ok(self.flags.clone()),
        }
    }
}
