//! `depthflow-foxglove`: a node of the graph that serves live pictures to the Foxglove app
//! over its WebSocket protocol (open Foxglove, "Open connection", `ws://ADDR`): the depth image,
//! the label image in colour, the detections drawn on the depth image, and each frame's
//! latency per stage (topics in the crate's documentation). It reads the edges latest-wins
//! (depthflow-runtime's relay), so a viewer on a slow link drops pictures, never frames of the
//! graph.

use anyhow::{Context, anyhow};
use clap::Parser;
use depthflow_contract::wire::{decode, decode_detections, decode_stats};
use depthflow_contract::{Edge, FrameHeader, SegmentsHeader, StageId};
use depthflow_foxglove::*;
use depthflow_runtime::relay::{parse_edge_list, run_relay};
use depthflow_runtime::{StageArgs, StageProcess, init_tracing, mono_ns};
use foxglove::messages::{
    Color, ImageAnnotations, Point2, PointsAnnotation, RawImage, TextAnnotation, Timestamp,
    points_annotation,
};
use foxglove::{Context as FoxContext, PartialMetadata, Schema, WebSocketServer};
use std::sync::Arc;
use std::time::Duration;

#[derive(Parser)]
#[command(
    name = "depthflow-foxglove",
    about = "depthflow Foxglove server: live depth, labels, detections and latency over WebSocket"
)]
struct Args {
    #[command(flatten)]
    stage: StageArgs,
    /// Address to serve on (`127.0.0.1:8765`; `0.0.0.0:8765` for other hosts).
    #[arg(long, default_value = "127.0.0.1:8765")]
    listen: std::net::SocketAddr,
    /// Edges to show, each with the QoS it runs with when not `--qos-in`'s; the stats are
    /// always read.
    #[arg(long, default_value = "raw_depth,segments,detections")]
    edges: String,
}

fn stamp(wall_ns: u64) -> Timestamp {
    Timestamp::new(
        (wall_ns / 1_000_000_000).min(u32::MAX as u64) as u32,
        (wall_ns % 1_000_000_000) as u32,
    )
}

fn color([r, g, b]: [f64; 3], a: f64) -> Color {
    Color { r, g, b, a }
}

fn annotations(wall_ns: u64, dets: &[depthflow_contract::Detection]) -> ImageAnnotations {
    let ts = Some(stamp(wall_ns));
    let mut out = ImageAnnotations {
        timestamp: ts,
        ..Default::default()
    };
    for b in boxes(dets) {
        out.points.push(PointsAnnotation {
            timestamp: ts,
            r#type: points_annotation::Type::LineLoop as i32,
            points: [(b.x0, b.y0), (b.x1, b.y0), (b.x1, b.y1), (b.x0, b.y1)]
                .into_iter()
                .map(|(x, y)| Point2 { x, y })
                .collect(),
            outline_color: Some(color(b.rgb, 1.0)),
            thickness: 2.0,
            ..Default::default()
        });
        out.texts.push(TextAnnotation {
            timestamp: ts,
            position: Some(Point2 {
                x: b.text_x,
                y: b.text_y,
            }),
            text: b.text,
            font_size: 12.0,
            text_color: Some(color([1.0, 1.0, 1.0], 1.0)),
            background_color: Some(color(b.rgb, 0.8)),
            ..Default::default()
        });
    }
    out
}

fn image(f: &FrameHeader, encoding: &str, step: u32, data: Vec<u8>) -> RawImage {
    RawImage {
        timestamp: Some(stamp(f.capture_wall_ns)),
        frame_id: FRAME_ID.into(),
        width: f.width,
        height: f.height,
        encoding: encoding.into(),
        step,
        data: data.into(),
    }
}

fn json_channel(
    ctx: &Arc<FoxContext>,
    topic: &str,
    name: &str,
    schema: serde_json::Value,
) -> anyhow::Result<Arc<foxglove::RawChannel>> {
    ctx.channel_builder(topic)
        .message_encoding("json")
        .schema(Schema::new(
            name,
            "jsonschema",
            schema.to_string().into_bytes(),
        ))
        .build_raw()
        .map_err(|e| anyhow!("channel {topic}: {e}"))
}

fn main() -> anyhow::Result<()> {
    init_tracing();
    let args = Args::parse();
    let mut edges = parse_edge_list(&args.edges, args.stage.qos_in)?;
    if let Some((e, _)) = edges.iter().find(|(e, _)| {
        !matches!(
            e,
            Edge::RawDepth | Edge::CleanDepth | Edge::Segments | Edge::Detections | Edge::Stats
        )
    }) {
        anyhow::bail!(
            "--edges: {} has no picture (raw_depth, clean_depth, segments, detections)",
            e.name()
        );
    }
    if !edges.iter().any(|(e, _)| *e == Edge::Stats) {
        edges.push((Edge::Stats, args.stage.qos_in));
    }

    let ctx = FoxContext::new();
    let depth = ctx.channel_builder(DEPTH_TOPIC).build::<RawImage>();
    let labels = ctx.channel_builder(LABELS_TOPIC).build::<RawImage>();
    let boxes = ctx
        .channel_builder(ANNOTATIONS_TOPIC)
        .build::<ImageAnnotations>();
    let latency = json_channel(&ctx, LATENCY_TOPIC, "depthflow.Latency", latency_schema())?;
    let stats = json_channel(&ctx, STATS_TOPIC, "depthflow.StageStats", stats_schema())?;
    let server = WebSocketServer::new()
        .name("depthflow")
        .context(&ctx)
        .bind(args.listen.ip().to_string(), args.listen.port())
        .start_blocking()
        .map_err(|e| anyhow!("foxglove server on {}: {e}", args.listen))
        .context("foxglove")?;
    tracing::info!(
        "foxglove server on ws://{}:{} (open it in Foxglove: Open connection)",
        args.listen.ip(),
        server.port()
    );

    let mut stage = StageProcess::named(StageId::External, "foxglove", &args.stage)?;
    let result = run_relay(
        &mut stage,
        &edges,
        Duration::from_millis(500),
        move |info, p| {
            let e = |err: depthflow_contract::ContractError| err.to_string();
            match info.edge {
                Edge::RawDepth | Edge::CleanDepth => {
                    let d = decode::<FrameHeader, u16>(&p.bytes).map_err(e)?;
                    let f = &d.header;
                    depth.log_with_time(
                        &image(f, "16UC1", f.width * 2, depth_mm_le(f, &d.payload)),
                        f.capture_wall_ns,
                    );
                }
                Edge::Segments => {
                    let d = decode::<SegmentsHeader, u16>(&p.bytes).map_err(e)?;
                    let f = &d.header.frame;
                    let rgb = depthflow_bag::colors::labels_rgb(&d.header, &d.payload);
                    labels.log_with_time(&image(f, "rgb8", f.width * 3, rgb), f.capture_wall_ns);
                }
                Edge::Detections => {
                    let d = decode_detections(&p.bytes).map_err(e)?;
                    let wall = d.header.frame.capture_wall_ns;
                    boxes.log_with_time(&annotations(wall, &d.payload), wall);
                    let meta = PartialMetadata {
                        log_time: Some(wall),
                    };
                    latency.log_with_meta(
                        latency_json(&d.header, mono_ns()).to_string().as_bytes(),
                        meta,
                    );
                }
                Edge::Stats => {
                    let s = decode_stats(&p.bytes).map_err(e)?;
                    stats.log(stats_json(&s).to_string().as_bytes());
                }
                _ => {}
            }
            Ok(())
        },
    );
    let _ = server.stop();
    result
}
