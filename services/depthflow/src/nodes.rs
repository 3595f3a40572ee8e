//! Nodes beside the six stages that `up` starts and supervises like stages: the Zenoh bridge
//! (`--zenoh`, or a manifest's `[zenoh]` table) and the Foxglove server (`--foxglove`). Each
//! reads edges latest-wins through its own taps, so none of them can slow the stages.

use anyhow::{Context, anyhow, bail};
use depthflow_contract::Edge;
use depthflow_remote::{DEFAULT_EDGES, ZenohSpec};
use depthflow_runtime::manifest::{Manifest, ZenohSection};
use std::path::PathBuf;

/// The flags `up`, `demo` and `bench` share.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct NodeArgs {
    /// Republish edges on Zenoh (`listen=tcp/0.0.0.0:7447`, `connect=tcp/HOST:7447`,
    /// `mode=peer|client|router`, `multicast=on|off`, `config=FILE`, comma-separated); overrides
    /// the manifest's `[zenoh]`.
    #[arg(long, value_name = "CONFIG")]
    pub zenoh: Option<String>,
    /// Edges the Zenoh bridge republishes (default `detections,stats`; e.g.
    /// `detections,stats,clean_depth,segments`).
    #[arg(long, value_name = "EDGES")]
    pub zenoh_edges: Option<String>,
    /// Serve live pictures to Foxglove (WebSocket, e.g. `127.0.0.1:8765`): depth, the label
    /// image in colour, the detections as image annotations, per-stage latency.
    #[arg(long, value_name = "ADDR")]
    pub foxglove: Option<std::net::SocketAddr>,
}

/// One extra node: its name in the stats and logs, its program and its own arguments (the
/// launcher adds the common ones: prefix, stats interval, iceoryx2 configuration).
#[derive(Debug, Clone, PartialEq)]
pub struct NodeSpec {
    pub name: &'static str,
    pub program: PathBuf,
    pub args: Vec<String>,
}

/// `listen=..,connect=..` from a manifest's `[zenoh]` table.
fn section_spec(s: &ZenohSection) -> anyhow::Result<ZenohSpec> {
    let mut spec = ZenohSpec {
        listen: s.listen.clone(),
        connect: s.connect.clone(),
        multicast: s.multicast,
        config: s.config.clone(),
        ..Default::default()
    };
    if let Some(m) = &s.mode {
        spec.mode = m.parse().map_err(|e| anyhow!("[zenoh]: {e}"))?;
    }
    spec.check().map_err(|e| anyhow!("[zenoh]: {e}"))?;
    Ok(spec)
}

/// A node's program beside this executable, or why it is not there.
fn program(name: &str, feature: &str) -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe().context("locate the depthflow executable")?;
    let p = exe
        .parent()
        .ok_or_else(|| anyhow!("executable has no folder"))?
        .join(name);
    if !p.exists() {
        bail!(
            "{} not found: it is built with the `{feature}` feature \
             (`cargo build --release --workspace --bins --features {feature}`, or `--all-features`)",
            p.display()
        );
    }
    Ok(p)
}

/// The extra nodes a run asks for. Typos in the flags or the table are errors here, before
/// anything starts.
pub fn extra_nodes(manifest: &Manifest, args: &NodeArgs) -> anyhow::Result<Vec<NodeSpec>> {
    let mut out = Vec::new();
    let spec = match (&args.zenoh, &manifest.zenoh) {
        (Some(s), _) => Some(ZenohSpec::parse(s)?),
        (None, Some(t)) => Some(section_spec(t)?),
        (None, None) => None,
    };
    let edges: Vec<Edge> = match (
        &args.zenoh_edges,
        manifest.zenoh.as_ref().and_then(|t| t.edges.as_ref()),
    ) {
        (Some(list), _) => depthflow_remote::parse_edges(list)?,
        (None, Some(list)) => depthflow_remote::parse_edges(&list.join(","))?,
        (None, None) => DEFAULT_EDGES.to_vec(),
    };
    if args.zenoh_edges.is_some() && spec.is_none() {
        bail!("--zenoh-edges needs --zenoh (or a [zenoh] table in the manifest)");
    }
    if let Some(spec) = spec {
        if edges.is_empty() {
            bail!("--zenoh-edges names no edge");
        }
        let list: Vec<String> = edges
            .iter()
            .map(|e| format!("{}={}", e.name(), manifest.qos(*e)))
            .collect();
        out.push(NodeSpec {
            name: "zenoh",
            program: program("depthflow-zenoh", "zenoh")?,
            args: vec![
                "--zenoh".into(),
                spec.to_arg(),
                "--edges".into(),
                list.join(","),
            ],
        });
    }
    if let Some(addr) = args.foxglove {
        let list: Vec<String> = [Edge::RawDepth, Edge::Segments, Edge::Detections]
            .iter()
            .map(|e| format!("{}={}", e.name(), manifest.qos(*e)))
            .collect();
        out.push(NodeSpec {
            name: "foxglove",
            program: program("depthflow-foxglove", "foxglove")?,
            args: vec![
                "--listen".into(),
                addr.to_string(),
                "--edges".into(),
                list.join(","),
            ],
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn manifest(extra: &str) -> Manifest {
        Manifest::parse(&format!(
            "[pipeline]\nname = \"t\"\n[[stage]]\nname = \"ingest\"\n{extra}"
        ))
        .unwrap()
    }

    #[test]
    fn nothing_asked_nothing_started() {
        assert!(
            extra_nodes(&manifest(""), &NodeArgs::default())
                .unwrap()
                .is_empty()
        );
    }

    #[test]
    fn typos_are_errors_before_anything_starts() {
        let a = NodeArgs {
            zenoh: Some("lisen=tcp/0.0.0.0:7447".into()),
            ..Default::default()
        };
        assert!(extra_nodes(&manifest(""), &a).is_err());
        let a = NodeArgs {
            zenoh: Some("listen=tcp/0.0.0.0:7447".into()),
            zenoh_edges: Some("detection".into()),
            ..Default::default()
        };
        assert!(extra_nodes(&manifest(""), &a).is_err());
        let a = NodeArgs {
            zenoh_edges: Some("detections".into()),
            ..Default::default()
        };
        assert!(extra_nodes(&manifest(""), &a).is_err());
        assert!(
            Manifest::parse("[pipeline]\nname = \"t\"\n[zenoh]\nlisten = [\"tcp/0.0.0.0:1\"]\nedgs = []\n[[stage]]\nname = \"ingest\"\n").is_err()
        );
        let m = manifest("");
        let mut bad = m.clone();
        bad.zenoh = Some(ZenohSection {
            mode: Some("server".into()),
            listen: vec!["tcp/0.0.0.0:1".into()],
            ..Default::default()
        });
        assert!(extra_nodes(&bad, &NodeArgs::default()).is_err());
    }

    #[test]
    fn the_manifest_table_gives_endpoints_and_edges() {
        let mut m = manifest("[edges]\nclean_depth = \"latest\"\n");
        m.zenoh = Some(ZenohSection {
            listen: vec!["tcp/127.0.0.1:7447".into()],
            edges: Some(vec!["detections".into(), "clean_depth".into()]),
            ..Default::default()
        });
        // The program exists only in a build with the feature; the arguments are what matter.
        match extra_nodes(&m, &NodeArgs::default()) {
            Ok(nodes) => assert_eq!(
                nodes[0].args,
                vec![
                    "--zenoh",
                    "listen=tcp/127.0.0.1:7447",
                    "--edges",
                    "detections=lossless,clean_depth=latest"
                ]
            ),
            Err(e) => assert!(e.to_string().contains("`zenoh` feature"), "{e}"),
        }
    }
}
