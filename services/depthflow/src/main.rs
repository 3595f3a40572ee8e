//! `depthflow`: the command a user runs. `up` starts the graph as processes; `demo` runs all
//! six stages on synthetic scenes with the default model; the offline commands (`process`,
//! `features`, `train`, `eval`) call the same library functions as the stage processes.

mod commands;
mod configs;
mod echo;
mod launch;
mod learn;
mod nodes;
mod observe;
mod outputs;
mod pipeline;
mod record;
mod remote;
mod soak;
mod summary;
mod top;
mod transport;

use anyhow::Context;
use clap::{Parser, Subcommand};
use depthflow_contract::{Qos, StageId};
use depthflow_runtime::manifest::Manifest;
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "depthflow",
    version,
    about = "Depth frames to named objects, as a graph of processes over iceoryx2"
)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(clap::Args, Debug, Clone)]
struct GraphArgs {
    /// Source spec FORMAT:PATH[?k=v&...] (tum:, washington-object:, washington-scenes:,
    /// nyu-raw:, images:, synthetic:, mcap:, rosbag:, freenect:, zenoh:, ros2:).
    #[arg(long)]
    source: Option<String>,
    /// Run the graph only up to this stage (ingest, preprocess, segment, descriptor, reduce,
    /// classify).
    #[arg(long)]
    until: Option<String>,
    /// Stop after this many frames have left the last stage.
    #[arg(long)]
    frames: Option<u64>,
    /// QoS of every edge, `lossless` or `latest` (overrides the manifest).
    #[arg(long)]
    qos: Option<Qos>,
    /// Write the last stage's outputs here (same files as `depthflow process --out`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Write the run summary as JSON.
    #[arg(long)]
    summary_json: Option<PathBuf>,
    /// Start the source again at its end.
    #[arg(long = "loop")]
    looping: bool,
    /// Source pace: `max` (as fast as the graph takes, the default) or frames per second.
    #[arg(long)]
    rate: Option<String>,
    /// Pace by the recording's time stamps.
    #[arg(long)]
    realtime: bool,
    /// Metres per count for `images:` sources.
    #[arg(long)]
    depth_scale: Option<f64>,
    /// Service name prefix (default: the manifest's).
    #[arg(long)]
    prefix: Option<String>,
    /// Serve Prometheus metrics on this address (e.g. 127.0.0.1:9464).
    #[arg(long)]
    metrics: Option<std::net::SocketAddr>,
    /// Trained model for descriptor, reduce and classify.
    #[arg(long)]
    model: Option<PathBuf>,
    #[command(flatten)]
    nodes: nodes::NodeArgs,
}

#[derive(Subcommand)]
enum Cmd {
    /// Start every stage of a manifest as its own process and supervise them.
    Up {
        /// Pipeline manifest (default deploy/pipelines/default.toml).
        manifest: Option<PathBuf>,
        #[command(flatten)]
        graph: GraphArgs,
    },
    /// Print what flows on a service (like `ros2 topic echo`).
    Echo {
        /// Edge name (raw_depth, clean_depth, segments, descriptors, embeddings, detections,
        /// ground_truth) or stats.
        service: String,
        /// Service name prefix of the graph to read (its `up --prefix` or manifest's).
        #[arg(long, env = "DEPTHFLOW_PREFIX", default_value = "depthflow")]
        prefix: String,
        /// QoS the edge was started with: `lossless` or `latest`.
        #[arg(long, default_value_t = Qos::Lossless)]
        qos: Qos,
        /// Exit after this many samples.
        #[arg(long)]
        count: Option<u64>,
        /// Read the edge from a remote graph's Zenoh bridge (`connect=tcp/HOST:7447`).
        #[arg(long, value_name = "CONFIG")]
        zenoh: Option<String>,
    },
    /// All six stages as processes on synthetic scenes with the default model.
    Demo {
        /// Stop after N frames (default: run until Ctrl-C).
        #[arg(long)]
        frames: Option<u64>,
        /// Write the run summary (counts, latencies per stage) as JSON to this file.
        #[arg(long)]
        summary_json: Option<PathBuf>,
        /// Serve Prometheus metrics on this address.
        #[arg(long)]
        metrics: Option<std::net::SocketAddr>,
        /// Use this model instead of the default one.
        #[arg(long)]
        model: Option<PathBuf>,
        /// Frames per second (default 15; `max` for as fast as the graph goes).
        #[arg(long, default_value = "15")]
        rate: String,
        /// Service name prefix (default: the default manifest's, `depthflow`).
        #[arg(long)]
        prefix: Option<String>,
        #[command(flatten)]
        nodes: nodes::NodeArgs,
    },
    /// Run the graph in this process (same library code as the stages) and write the last
    /// stage's outputs per frame.
    Process {
        /// Source spec FORMAT:PATH[?k=v&...] (the formats of `up --source`).
        #[arg(long)]
        source: String,
        /// Last stage to run: ingest, preprocess, segment, descriptor, reduce or classify.
        #[arg(long, default_value = "classify")]
        until: String,
        /// Folder for the per-frame files of the last stage (`<stem>_detections.json`, ...).
        #[arg(long)]
        out: PathBuf,
        /// Trained model (needed when the graph runs past segment).
        #[arg(long)]
        model: Option<PathBuf>,
        /// Stop after this many frames (default: the whole source).
        #[arg(long)]
        frames: Option<u64>,
        /// Manifest whose stage configurations to use (default: the default manifest).
        #[arg(long)]
        manifest: Option<PathBuf>,
    },
    /// One CSV row of descriptors per object segment of a dataset.
    Features {
        /// Labelled data as a source spec (repeatable), e.g. `washington-object:DIR`.
        #[arg(long, required = true)]
        dataset: Vec<String>,
        /// Model whose descriptor codebooks to use (default: learn them from the dataset).
        #[arg(long)]
        model: Option<PathBuf>,
        /// CSV file to write (`category,instance,video,frame,segment,f0,...`).
        #[arg(long)]
        out: PathBuf,
        /// Object outlines the rows are computed on: the dataset's masks, the segment stage's
        /// objects, or `auto` (segments in whole scenes, masks on object crops).
        #[arg(long, value_enum, default_value_t = learn::MaskMode::Dataset)]
        mask: learn::MaskMode,
        /// Only objects of these classes (comma-separated; default: all).
        #[arg(long, value_delimiter = ',')]
        classes: Option<Vec<String>>,
    },
    /// Train a model (descriptor codebooks, Isomap, classifier) from datasets.
    Train {
        /// Labelled data as a source spec (repeatable), e.g. `washington-object:DIR`,
        /// `synthetic:1`, `'mcap:mug.mcap?label=coffee_mug'`.
        #[arg(long, required = true)]
        dataset: Vec<String>,
        /// Only objects of these classes (comma-separated; default: all).
        #[arg(long, value_delimiter = ',')]
        classes: Option<Vec<String>>,
        /// Model file to write.
        #[arg(long)]
        out: PathBuf,
        /// Classifier: `ksp` (kernel sliding perceptron, the paper's), `svm`, `rf` or `mlp`;
        /// overrides the configuration's.
        #[arg(long, default_value = "ksp")]
        classifier: String,
        /// Training configuration (TOML: descriptor, isomap, classifier tables).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Object outlines to learn from: `auto` takes the segment stage's for whole scenes
        /// and the dataset's masks for object crops.
        #[arg(long, value_enum, default_value_t = learn::MaskMode::Auto)]
        mask: learn::MaskMode,
    },
    /// Evaluate a model, or cross-validate, and write a report.
    Eval {
        /// Labelled data as a source spec (repeatable), e.g. `washington-scenes:DIR`.
        #[arg(long, required = true)]
        dataset: Vec<String>,
        /// Model to evaluate (default: cross-validate, see `--folds`, `--leave-*-out`).
        #[arg(long)]
        model: Option<PathBuf>,
        /// Cross-validate with this many folds (default 10 without `--model` or `--leave-*-out`).
        #[arg(long)]
        folds: Option<usize>,
        /// Cross-validate leaving one object instance out at a time.
        #[arg(long)]
        leave_instance_out: bool,
        /// Cross-validate leaving one video (recording) of an instance out at a time.
        #[arg(long)]
        leave_video_out: bool,
        /// Classifier to train in cross-validation: `ksp`, `svm`, `rf` or `mlp`.
        #[arg(long, default_value = "ksp")]
        classifier: String,
        /// Only objects of these classes (comma-separated; default: all).
        #[arg(long, value_delimiter = ',')]
        classes: Option<Vec<String>>,
        /// Cross-validate every pair of descriptor kernels (1-5) and KSP iterations
        /// (repeatable), e.g. `--sweep kernels=1,2,3 --sweep iterations=10,15,20,25`
        #[arg(long)]
        sweep: Vec<String>,
        /// Training configuration for cross-validation (TOML, as `train --config`).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Object outlines the labelled objects are classified (and cross-validation trains)
        /// with; `dataset` by default, the paper's protocol.
        #[arg(long, value_enum, default_value_t = learn::MaskMode::Dataset)]
        mask: learn::MaskMode,
        /// Folder to write `report.json` and the SVG plots (confusion, ...) into.
        #[arg(long)]
        report: PathBuf,
    },
    /// Record what flows (depth, camera info, labels, detections) to MCAP.
    Record {
        /// MCAP file to write.
        #[arg(long)]
        out: PathBuf,
        /// Service name prefix of the graph to record (its `up --prefix` or manifest's).
        #[arg(long, env = "DEPTHFLOW_PREFIX", default_value = "depthflow")]
        prefix: String,
        /// QoS the graph's edges run with: `lossless` or `latest`.
        #[arg(long, default_value_t = Qos::Lossless)]
        qos: Qos,
        /// Stop after this many depth frames.
        #[arg(long)]
        frames: Option<u64>,
        /// Stop after this many seconds.
        #[arg(long)]
        seconds: Option<f64>,
    },
    /// Measure the full graph (fps, latency, CPU, RSS per stage), or `bench transport`.
    Bench {
        /// `transport`: one hop through iceoryx2 against a Unix socket copy.
        what: Option<String>,
        /// Source spec FORMAT:PATH[?k=v&...], looped; a finite one is decoded into memory first.
        #[arg(long, default_value = "synthetic:1?frames=1000")]
        source: String,
        /// Stop after this many frames have left the last stage (not with `--soak`).
        #[arg(long, default_value_t = 900)]
        frames: u64,
        /// `max` (as fast as the graph goes) or frames per second.
        #[arg(long, default_value = "max")]
        rate: String,
        /// Write the run summary as JSON (with `--soak`: the soak report; with `transport`:
        /// its rows).
        #[arg(long)]
        json: Option<PathBuf>,
        /// Trained model (default: the default model when the graph runs past segment).
        #[arg(long)]
        model: Option<PathBuf>,
        /// Manifest (default: the default graph).
        #[arg(long)]
        manifest: Option<PathBuf>,
        /// Service name prefix (default: the manifest's; `soak<PID>` with `--soak`).
        #[arg(long)]
        prefix: Option<String>,
        /// Soak: run the graph this long (`90s`, `30m`, `2h`; lossless, the source looped),
        /// read every stage's RSS, open fds and CPU once a minute, and report their growth.
        #[arg(long)]
        soak: Option<String>,
        /// Soak: seconds between resource readings.
        #[arg(long, default_value_t = 60.0)]
        sample_every: f64,
        /// Read the source's files as they come, instead of decoding a finite source into
        /// memory before the clock starts (the default: a replay then costs what a sensor
        /// costs).
        #[arg(long)]
        no_preload: bool,
        #[command(flatten)]
        nodes: nodes::NodeArgs,
    },
    /// Datasets made by the project.
    Dataset {
        #[command(subcommand)]
        cmd: DatasetCmd,
    },
    /// Live terminal view of every stage's stats.
    Top {
        /// Service name prefix of the graph to watch (its `up --prefix` or manifest's).
        #[arg(long, env = "DEPTHFLOW_PREFIX", default_value = "depthflow")]
        prefix: String,
        /// Watch a remote graph through its Zenoh bridge (`connect=tcp/HOST:7447`).
        #[arg(long, value_name = "CONFIG")]
        zenoh: Option<String>,
    },
    /// Every stage's stats (JSON for scripts).
    Stats {
        /// Service name prefix of the graph to read (its `up --prefix` or manifest's).
        #[arg(long, env = "DEPTHFLOW_PREFIX", default_value = "depthflow")]
        prefix: String,
        /// Print JSON instead of a table (a line each second; indented with `--once`).
        #[arg(long)]
        json: bool,
        /// Print once after listening 1.5 s (2.5 s with `--zenoh`) and exit; an error if none came.
        #[arg(long)]
        once: bool,
        /// A remote graph's stats through its Zenoh bridge (`connect=tcp/HOST:7447`).
        #[arg(long, value_name = "CONFIG")]
        zenoh: Option<String>,
    },
}

#[derive(Subcommand)]
enum DatasetCmd {
    /// Render synthetic scenes into the Washington layouts.
    Synth {
        /// Seed of the synthetic stream (as in `synthetic:SEED`), with the default scenes.
        #[arg(long, required_unless_present = "source", conflicts_with = "source")]
        seed: Option<u64>,
        /// Frames to write (with `--source`, instead of the spec's `frames`).
        #[arg(long, required_unless_present = "source")]
        frames: Option<usize>,
        /// The scenes of a `synthetic:SEED?...` spec (close, cut, elevation, classes, ...),
        /// as `train`, `eval` and `up` read them.
        #[arg(long)]
        source: Option<String>,
        /// Folder to write the dataset into.
        #[arg(long)]
        out: PathBuf,
        /// Folder layout to write (read back by `washington-object:` or `washington-scenes:`).
        #[arg(long, value_parser = ["washington-object", "washington-scenes"])]
        layout: String,
    },
}

fn parse_stage(s: &str) -> anyhow::Result<StageId> {
    StageId::from_name(s).ok_or_else(|| {
        anyhow::anyhow!(
            "unknown stage `{s}` (ingest, preprocess, segment, descriptor, reduce, classify)"
        )
    })
}

fn up_options(g: &GraphArgs) -> anyhow::Result<launch::UpOptions> {
    Ok(launch::UpOptions {
        source: g.source.clone(),
        until: g.until.as_deref().map(parse_stage).transpose()?,
        frames: g.frames,
        qos: g.qos,
        out: g.out.clone(),
        summary_json: g.summary_json.clone(),
        looping: g.looping,
        rate: g.rate.clone(),
        realtime: g.realtime,
        depth_scale: g.depth_scale,
        prefix: g.prefix.clone(),
        metrics: g.metrics,
        model: g.model.clone(),
        nodes: g.nodes.clone(),
        ..Default::default()
    })
}

fn main() -> anyhow::Result<()> {
    depthflow_runtime::init_tracing();
    let cli = Cli::parse();
    match cli.command {
        Cmd::Up { manifest, graph } => {
            let m = match manifest {
                Some(p) => Manifest::load(&p)?,
                None => launch::default_manifest()?,
            };
            // Before anything else (the default model may have to be trained first).
            configs::check_manifest(&m)?;
            let mut opts = up_options(&graph)?;
            // Stages past segment need a model: the manifest's, --model, or the default one.
            let depth = opts
                .until
                .map(|u| m.stages.iter().take_while(|s| s.name != u.name()).count() + 1)
                .unwrap_or(m.stages.len());
            if depth > 3 && opts.model.is_none() && m.pipeline.model.is_none() {
                opts.model = Some(commands::default_model()?);
            }
            let summary = launch::up(m, &opts).context("depthflow up")?;
            summary.print();
        }
        Cmd::Echo {
            service,
            prefix,
            qos,
            count,
            zenoh,
        } => match zenoh {
            None => echo::run(&service, &prefix, qos, count)?,
            #[cfg(feature = "zenoh")]
            Some(z) => remote::echo(&service, &prefix, count, &z)?,
            #[cfg(not(feature = "zenoh"))]
            Some(_) => return Err(remote::unavailable()),
        },
        Cmd::Demo {
            frames,
            summary_json,
            metrics,
            model,
            rate,
            prefix,
            nodes,
        } => commands::demo(frames, summary_json, metrics, model, rate, prefix, nodes)?,
        Cmd::Process {
            source,
            until,
            out,
            model,
            frames,
            manifest,
        } => commands::process(&source, parse_stage(&until)?, &out, model, frames, manifest)?,
        Cmd::Features {
            dataset,
            model,
            out,
            mask,
            classes,
        } => commands::features(&dataset, model, &out, mask, classes)?,
        Cmd::Train {
            dataset,
            classes,
            out,
            classifier,
            config,
            mask,
        } => commands::train(&dataset, classes, &out, &classifier, config, mask)?,
        Cmd::Eval {
            dataset,
            model,
            folds,
            leave_instance_out,
            leave_video_out,
            classifier,
            classes,
            sweep,
            config,
            mask,
            report,
        } => commands::eval(commands::EvalArgs {
            datasets: dataset,
            model,
            folds,
            leave_instance_out,
            leave_video_out,
            classifier,
            classes,
            sweep,
            config,
            mask,
            report,
        })?,
        Cmd::Dataset {
            cmd:
                DatasetCmd::Synth {
                    seed,
                    frames,
                    source,
                    out,
                    layout,
                },
        } => commands::dataset_synth(seed, frames, source.as_deref(), &out, &layout)?,
        Cmd::Record {
            out,
            prefix,
            qos,
            frames,
            seconds,
        } => record::record(&out, &prefix, qos, frames, seconds)?,
        Cmd::Bench {
            what: None,
            source,
            rate,
            json,
            model,
            manifest,
            prefix,
            soak: Some(d),
            sample_every,
            no_preload,
            ..
        } => {
            if !(sample_every.is_finite() && sample_every > 0.0) {
                anyhow::bail!("--sample-every must be a positive number of seconds");
            }
            let r = soak::soak(
                soak::parse_duration(&d)?,
                &source,
                &rate,
                manifest,
                model,
                json.as_deref(),
                prefix,
                std::time::Duration::from_secs_f64(sample_every),
                !no_preload,
            )?;
            soak::print(&r);
        }
        Cmd::Bench {
            what,
            source,
            frames,
            rate,
            json,
            model,
            manifest,
            prefix,
            no_preload,
            nodes,
            ..
        } => match what.as_deref() {
            Some("transport") => {
                let rows = transport::bench_transport(1.0)?;
                transport::print_transport(&rows);
                if let Some(p) = json {
                    std::fs::write(&p, serde_json::to_string_pretty(&rows)? + "\n")?;
                }
            }
            Some(o) => anyhow::bail!("unknown benchmark `{o}` (transport, or none for the graph)"),
            None => commands::bench(
                &source,
                frames,
                &rate,
                json,
                model,
                manifest,
                prefix,
                nodes,
                !no_preload,
            )?,
        },
        Cmd::Top { prefix, zenoh } => top::top(&prefix, zenoh.as_deref())?,
        Cmd::Stats {
            prefix,
            json,
            once,
            zenoh,
        } => top::stats(&prefix, json, once, zenoh.as_deref())?,
    }
    Ok(())
}
