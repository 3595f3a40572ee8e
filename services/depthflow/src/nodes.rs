//! Nodes beside the six stages that `up` starts and supervises like stages: the Zenoh bridge
//! (`--zenoh`, or a manifest's `[zenoh]` table), the Foxglove server (`--foxglove`) and the
//! ROS 2 bridge (`--ros2`, or a manifest's `[ros2]` with `enabled = true`). Each reads edges
//! latest-wins through its own taps, so none of them can slow the stages.

use anyhow::{Context, anyhow, bail};
use depthflow_contract::{Edge, StageId};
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
    /// Publish detections, depth and camera info on ROS 2 topics (DDS domain from
    /// ROS_DOMAIN_ID; topics and QoS in the manifest's [ros2]; needs the `ros2` feature).
    #[arg(long)]
    pub ros2: bool,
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
    if let Some(node) = ros2_node(manifest, args.ros2)? {
        out.push(node);
    }
    Ok(out)
}

/// The ROS 2 bridge (`depthflow-ros2`) when `--ros2` or the manifest's `[ros2] enabled` asks
/// for it: it taps the detections edge (when the graph has a classify stage) and the cleaned
/// depth (the raw depth when the graph has no preprocess stage) with the QoS the graph runs
/// them with, and gets the `[ros2]` table as its configuration, checked here first.
fn ros2_node(manifest: &Manifest, flag: bool) -> anyhow::Result<Option<NodeSpec>> {
    let config = crate::configs::check_ros2(manifest)?;
    if !(flag || config.enabled) {
        return Ok(None);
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
    let table = toml::to_string(&manifest.ros2.clone().unwrap_or_default()).context("[ros2]")?;
    Ok(Some(NodeSpec {
        name: "ros2",
        program: program("depthflow-ros2", "ros2")?,
        args: vec![
            "--config".into(),
            table,
            "--detections-qos".into(),
            detections,
            "--depth-edge".into(),
            depth_edge.name().into(),
            "--depth-qos".into(),
            manifest.qos(depth_edge).to_string(),
        ],
    }))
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
    fn ros2_table_typos_are_errors_with_or_without_the_flag() {
        let m = manifest("[ros2]\n[ros2.depth]\ntopik = \"/x\"\n");
        for flag in [false, true] {
            let a = NodeArgs {
                ros2: flag,
                ..Default::default()
            };
            let e = extra_nodes(&m, &a).unwrap_err().to_string();
            assert!(e.contains("depth.topik"), "{e}");
        }
        // A table that does not ask for the bridge starts nothing.
        let m = manifest("[ros2]\nframe_id = \"head\"\n");
        assert!(extra_nodes(&m, &NodeArgs::default()).unwrap().is_empty());
    }

    #[test]
    fn ros2_taps_the_edges_the_graph_has() {
        let m = manifest(
            "[edges]\nclean_depth = \"latest\"\n[ros2]\nenabled = true\n\
             [[stage]]\nname = \"preprocess\"\n[[stage]]\nname = \"segment\"\n\
             [[stage]]\nname = \"descriptor\"\n[[stage]]\nname = \"reduce\"\n\
             [[stage]]\nname = \"classify\"\n",
        );
        // The program exists only in a build with the feature; the arguments are what matter.
        match extra_nodes(&m, &NodeArgs::default()) {
            Ok(nodes) => {
                assert_eq!(nodes[0].name, "ros2");
                let a = &nodes[0].args;
                assert_eq!(a[0], "--config");
                assert!(a[1].contains("enabled = true"), "{}", a[1]);
                assert_eq!(
                    a[2..],
                    [
                        "--detections-qos",
                        "lossless",
                        "--depth-edge",
                        "clean_depth",
                        "--depth-qos",
                        "latest"
                    ]
                );
            }
            Err(e) => assert!(e.to_string().contains("`ros2` feature"), "{e}"),
        }
        let a = NodeArgs {
            ros2: true,
            ..Default::default()
        };
        match extra_nodes(&manifest(""), &a) {
            Ok(nodes) => assert_eq!(
                nodes[0].args[2..],
                [
                    "--detections-qos",
                    "off",
                    "--depth-edge",
                    "raw_depth",
                    "--depth-qos",
                    "lossless"
                ]
            ),
            Err(e) => assert!(e.to_string().contains("`ros2` feature"), "{e}"),
        }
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
