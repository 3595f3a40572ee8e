//! `depthflow-zenoh`: a node of the graph that republishes edges on Zenoh under
//! `depthflow/<prefix>/<edge>`, the contract's bytes as payload and a bridge stamp attached
//! (see depthflow-remote). It reads each edge like any tap and leaves the bytes in a
//! latest-wins outbox that a second thread sends from (depthflow-runtime's relay): a slow or
//! cut network costs the graph nothing, the outbox drops (and counts) what the network could
//! not take. Its own stats (`zenoh`: in = samples read, out = sent, dropped, rejected) go out
//! on the stats edge, so `top` shows them here and on other hosts.

use anyhow::Context;
use clap::Parser;
use depthflow_contract::StageId;
use depthflow_remote::session::{EdgePublisher, open};
use depthflow_remote::{BridgeStamp, ZenohSpec};
use depthflow_runtime::relay::{parse_edge_list, run_relay};
use depthflow_runtime::{StageArgs, StageProcess, init_tracing, mono_ns, wall_ns};
use std::time::Duration;

#[derive(Parser)]
#[command(
    name = "depthflow-zenoh",
    about = "depthflow Zenoh bridge: republishes edges of the graph on Zenoh"
)]
struct Args {
    #[command(flatten)]
    stage: StageArgs,
    /// Zenoh: `listen=ENDPOINT`, `connect=ENDPOINT`, `mode=peer|client|router`,
    /// `multicast=on|off`, `config=FILE`, comma-separated.
    #[arg(long)]
    zenoh: String,
    /// Edges to republish, each with the QoS it runs with when not `--qos-in`'s
    /// (`detections,stats,clean_depth=latest`).
    #[arg(long, default_value = "detections,stats")]
    edges: String,
}

fn main() -> anyhow::Result<()> {
    init_tracing();
    let args = Args::parse();
    let spec = ZenohSpec::parse(&args.zenoh)?;
    let edges = parse_edge_list(&args.edges, args.stage.qos_in)?;
    let prefix = args.stage.prefix.clone();

    // Zenoh first: a bad endpoint fails the start, before the launcher counts the node ready.
    let session = open(&spec).context("zenoh")?;
    let publishers = edges
        .iter()
        .map(|(e, _)| EdgePublisher::declare(&session, &prefix, *e))
        .collect::<Result<Vec<_>, _>>()?;
    tracing::info!(
        "zenoh session {} ({}): {}",
        session.zid(),
        spec.to_arg(),
        publishers
            .iter()
            .map(|p| p.key.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    );

    let mut stage = StageProcess::named(StageId::External, "zenoh", &args.stage)?;
    let result = run_relay(
        &mut stage,
        &edges,
        Duration::from_secs(2),
        move |info, p| {
            let stamp = BridgeStamp {
                sent_mono_ns: mono_ns(),
                sent_wall_ns: wall_ns(),
                index: info.index,
                dropped: info.dropped,
            };
            publishers[info.slot]
                .put(p.bytes, &stamp)
                .map_err(|e| e.to_string())
        },
    );
    // A sender still blocked on a cut link must not hold the exit (nor must closing the
    // session wait for it).
    std::mem::forget(session);
    result
}
