//! The [`Stage`] trait, its runner (one process per stage, over iceoryx2) and its offline
//! runner (every stage in one process): one implementation, two runtimes.

use crate::args::StageCli;
use crate::edge::Input;
use crate::join::{Held, Join, JoinLimits};
use crate::port::{Frame, Port};
use crate::stage::StageProcess;
use anyhow::{Context, anyhow};
use depthflow_contract::{Edge, EdgeHeader, FrameHeader, StageId};
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::ipc;
use std::any::Any;
use std::cell::RefCell;
use std::collections::HashMap;
use std::marker::PhantomData;

type Ipc = ipc::Service;

/// A stage of the graph: a typed input, a typed output and a per-frame step, the shape of
/// copper-rs's `CuTask` (`Config`, `Input`, `Output`, `new`, `process`). The same value runs
/// in a stage process ([`run`]) and in the offline runner ([`OfflineStage`]), so offline
/// results equal live results by construction.
///
/// ```
/// use depthflow_contract::{FrameHeader, Intrinsics, StageId};
/// use depthflow_runtime::port::{CleanDepth, Frame, RawDepth};
/// use depthflow_runtime::{EdgeStore, OfflineStage, Stage};
///
/// /// Drops depth beyond a range (a sensor's unreliable far readings).
/// struct FarClip {
///     max_counts: u16,
/// }
///
/// #[derive(serde::Deserialize)]
/// #[serde(deny_unknown_fields)]
/// struct FarClipConfig {
///     max_counts: u16,
/// }
///
/// impl Stage for FarClip {
///     const ID: StageId = StageId::Preprocess;
///     type Config = FarClipConfig;
///     type Input = RawDepth;
///     type Output = CleanDepth;
///
///     fn new(config: FarClipConfig) -> anyhow::Result<Self> {
///         Ok(FarClip { max_counts: config.max_counts })
///     }
///
///     fn output_len(&mut self, input: &Frame<'_, RawDepth>) -> anyhow::Result<usize> {
///         Ok(input.frame().pixel_count())
///     }
///
///     fn process(
///         &mut self,
///         input: Frame<'_, RawDepth>,
///         _header: &mut FrameHeader,
///         output: &mut [u16],
///     ) -> anyhow::Result<()> {
///         for (o, &d) in output.iter_mut().zip(input.payload) {
///             *o = if d > self.max_counts { 0 } else { d };
///         }
///         Ok(())
///     }
/// }
///
/// // The stage's main.rs is one line: `fn main() -> anyhow::Result<()> {
/// // depthflow_runtime::run::<FarClip>() }`. Offline, the same value runs on a frame:
/// let mut stage = FarClip::new(toml::from_str("max_counts = 1500")?)?;
/// let mut frame = FrameHeader { width: 4, height: 1, ..Default::default() };
/// frame.set_intrinsics(Intrinsics::WASHINGTON);
/// let mut edges = EdgeStore::default();
/// edges.put::<RawDepth>(frame, vec![900, 1600, 0, 1500]);
/// stage.step(&mut edges)?;
/// let (header, clean) = edges.get::<CleanDepth>().expect("the stage's output");
/// assert_eq!(clean, &[900, 0, 0, 1500]);
/// assert_eq!(header.width, 4, "the output header starts as the input's");
/// # Ok::<(), anyhow::Error>(())
/// ```
pub trait Stage: Sized + 'static {
    /// The stage's id: its hop stamps and stats carry it.
    const ID: StageId;
    /// The stage's `[stage.config]` table (unknown keys should be errors:
    /// `#[serde(deny_unknown_fields)]`).
    type Config: serde::de::DeserializeOwned;
    /// One edge ([`Port`]) or a join of two ([`Joined`]).
    type Input: Inputs;
    type Output: Port;

    fn new(config: Self::Config) -> anyhow::Result<Self>;

    /// Output elements to expect (the first loan's size; later ones grow as needed).
    fn output_hint(&self) -> usize {
        640 * 480
    }

    /// How many output elements this input needs (the output sample is loaned at that
    /// size). A stage whose output size depends on its result may do the work here and keep
    /// it for [`Stage::process`]. An error rejects the frame (counted, logged, the stream
    /// goes on).
    fn output_len(&mut self, input: &InputFrames<'_, Self>) -> anyhow::Result<usize>;

    /// Writes the output: `header` starts as a default header with the input's frame header
    /// (the runtime adds the hop stamp), `output` has [`Stage::output_len`] elements. An
    /// error rejects the frame.
    fn process(
        &mut self,
        input: InputFrames<'_, Self>,
        header: &mut <Self::Output as Port>::Header,
        output: &mut [<Self::Output as Port>::Elem],
    ) -> anyhow::Result<()>;
}

/// What a stage's [`Stage::process`] gets.
pub type InputFrames<'a, S> = <<S as Stage>::Input as Inputs>::Frames<'a>;

/// What [`Inputs::drain`] calls per complete input: the process, the frames, the time the
/// primary sample was taken.
pub type EachInput<'e, I> =
    dyn for<'a> FnMut(&mut StageProcess, <I as Inputs>::Frames<'a>, u64) -> anyhow::Result<()> + 'e;

/// A stage's input as the runtime opens it live and finds it offline: one edge (every
/// [`Port`] is one) or a [`Joined`] pair.
pub trait Inputs: 'static {
    /// What the stage gets per frame.
    type Frames<'a>;
    /// The open subscribers (and any samples held) of a stage process.
    type Live;

    fn open(process: &StageProcess) -> anyhow::Result<Self::Live>;
    fn listeners(live: &Self::Live) -> Vec<&Listener<Ipc>>;
    /// Calls `each` with every complete input that has arrived (this replica's frames,
    /// validated) and the time its primary sample was taken; returns when none is left.
    fn drain(
        live: &Self::Live,
        process: &mut StageProcess,
        each: &mut EachInput<'_, Self>,
    ) -> anyhow::Result<()>;
    /// The frames of the offline runner's buffers.
    fn from_store(store: &EdgeStore) -> anyhow::Result<Self::Frames<'_>>;
    /// The frame header the output starts from (the primary input's).
    fn frame(frames: &Self::Frames<'_>) -> FrameHeader;
}

impl<P: Port> Inputs for P {
    type Frames<'a> = Frame<'a, P>;
    type Live = Input<P::Elem, P::Header>;

    fn open(process: &StageProcess) -> anyhow::Result<Self::Live> {
        process.input::<P::Elem, P::Header>(P::EDGE)
    }
    fn listeners(live: &Self::Live) -> Vec<&Listener<Ipc>> {
        vec![live.listener()]
    }
    fn drain(
        live: &Self::Live,
        process: &mut StageProcess,
        each: &mut EachInput<'_, Self>,
    ) -> anyhow::Result<()> {
        while let Some(r) = live.receive(process)? {
            each(process, Frame::new(r.header(), r.payload()), r.received_ns)?;
        }
        Ok(())
    }
    fn from_store(store: &EdgeStore) -> anyhow::Result<Self::Frames<'_>> {
        store.frame::<P>()
    }
    fn frame(frames: &Self::Frames<'_>) -> FrameHeader {
        *frames.frame()
    }
}

/// Two edges joined by frame sequence: `A` is the primary input (counted in `frames_in`,
/// split among replicas, its header starts the output's), `B` a side input. Live, the pairing
/// is [`Join`]'s: samples wait in shared memory while a side holds at
/// most [`JOIN_LIMITS`]`.max_shared`, later partners are copied out, a side ahead of the
/// newest pair is held back, and a partner lost upstream is dropped once
/// [`JOIN_LIMITS`]`.overtaken` newer pairs have completed (each dropped sample is logged and
/// counted as rejected). Offline, both edges are in the runner's buffers.
pub struct Joined<A, B>(PhantomData<(A, B)>);

/// The limits of every [`Joined`] input. Three samples per input stay in shared memory (the
/// edges' `borrowed` limit is 4, see [`crate::EdgeSizing`]), later partners are copied out.
/// Two frames ahead of the newest pair hold an input back: with the side input's queue of 2
/// that keeps the primary queue fed (the descriptor is the slowest stage), and a killed
/// joining stage loses no more than what it holds and its queues (everything between the
/// fan-out upstream and it: its side input comes with the frame its primary's producers get).
/// 64 frames bound each side when one input stops (8 replicas upstream, each a queue of 4 and
/// a frame in hand, stay below). A partner lost with a killed upstream process is dropped once
/// 32 pairs have completed since it came; a real one is never that far behind (a replica
/// holding a frame stops its lossless publisher four frames later).
pub const JOIN_LIMITS: JoinLimits = JoinLimits {
    max_shared: 3,
    max_ahead: 2,
    max_held: 64,
    overtaken: 32,
};

type JoinOf<A, B> = Join<
    Held<<A as Port>::Elem, <A as Port>::Header>,
    Held<<B as Port>::Elem, <B as Port>::Header>,
>;

/// A stage process's end of a [`Joined`] input: the two subscribers and the join.
pub struct JoinLive<A: Port, B: Port> {
    a: Input<A::Elem, A::Header>,
    b: Input<B::Elem, B::Header>,
    join: RefCell<JoinOf<A, B>>,
    latest: bool,
}

impl<A: Port, B: Port> Inputs for Joined<A, B> {
    type Frames<'a> = (Frame<'a, A>, Frame<'a, B>);
    type Live = JoinLive<A, B>;

    fn open(process: &StageProcess) -> anyhow::Result<Self::Live> {
        Ok(JoinLive {
            a: process.input::<A::Elem, A::Header>(A::EDGE)?,
            b: process.side_input::<B::Elem, B::Header>(B::EDGE)?,
            join: RefCell::new(Join::new(JOIN_LIMITS)),
            latest: process.args().qos_in == depthflow_contract::Qos::Latest,
        })
    }
    fn listeners(live: &Self::Live) -> Vec<&Listener<Ipc>> {
        vec![live.a.listener(), live.b.listener()]
    }
    fn drain(
        live: &Self::Live,
        process: &mut StageProcess,
        each: &mut EachInput<'_, Self>,
    ) -> anyhow::Result<()> {
        let mut join = live.join.borrow_mut();
        loop {
            let mut progressed = false;
            let mut dropped = Vec::new();
            if join.wants_a()
                && let Some(s) = live.a.receive(process)?
            {
                dropped.extend(join.push_a(s.frame().sequence, s.into()));
                progressed = true;
            }
            if join.wants_b()
                && let Some(s) = live.b.receive(process)?
            {
                dropped.extend(join.push_b(s.frame().sequence, s.into()));
                progressed = true;
            }
            while let Some((_, a, b)) = join.next_pair() {
                progressed = true;
                let frames = (
                    Frame::new(a.header(), a.payload()),
                    Frame::new(b.header(), b.payload()),
                );
                each(process, frames, a.received_ns())?;
            }
            if !dropped.is_empty() {
                tracing::warn!(
                    sequences = ?dropped,
                    "join full ({} held): the oldest waiting sample(s) dropped",
                    JOIN_LIMITS.max_held
                );
            }
            // On `latest` edges a frame lost on one input leaves its partner behind for ever.
            let overtaken = if live.latest {
                join.drop_overtaken()
            } else {
                Vec::new()
            };
            let expired = join.expire();
            if !expired.is_empty() {
                tracing::warn!(
                    sequences = ?expired,
                    "no partner while {} newer frames paired: dropped",
                    JOIN_LIMITS.overtaken
                );
            }
            let lost = dropped.len() + overtaken.len() + expired.len();
            if lost > 0 {
                process.stats_mut().rejected += lost as u64;
            }
            if !progressed {
                return Ok(());
            }
        }
    }
    fn from_store(store: &EdgeStore) -> anyhow::Result<Self::Frames<'_>> {
        Ok((store.frame::<A>()?, store.frame::<B>()?))
    }
    fn frame(frames: &Self::Frames<'_>) -> FrameHeader {
        *frames.0.frame()
    }
}

/// A source of the graph (ingest): it owns its outputs (a stream and any side services) and
/// publishes one frame per [`SourceStage::produce`] call.
pub trait SourceStage: Sized + 'static {
    const ID: StageId;
    type Config: serde::de::DeserializeOwned;

    /// Opens the source and its outputs (through `process`).
    fn new(config: Self::Config, process: &StageProcess) -> anyhow::Result<Self>;
    /// Publishes the next frame (or counts a bad one as rejected); false when the source is
    /// exhausted.
    fn produce(&mut self, process: &mut StageProcess) -> anyhow::Result<bool>;
}

/// The command line of a stage program (`depthflow-<stage>`), parsed; logging started.
fn start<C: serde::de::DeserializeOwned>(id: StageId) -> anyhow::Result<(StageProcess, C)> {
    use clap::{Args, FromArgMatches};
    crate::init_tracing();
    // Once per process; clap keeps `&'static str`s.
    let leak = |s: String| -> &'static str { Box::leak(s.into_boxed_str()) };
    let command = StageCli::augment_args(
        clap::Command::new(leak(format!("depthflow-{}", id.name())))
            .about(leak(format!(
                "depthflow {} stage (`depthflow up` starts it with --stage-args; by hand, give \
                 the flags)",
                id.name()
            )))
            .version(env!("CARGO_PKG_VERSION")),
    );
    let cli = StageCli::from_arg_matches(&command.get_matches())?;
    let process = StageProcess::new(id, &cli.resolve()?)?;
    let config = process
        .config::<C>()
        .with_context(|| format!("{} stage", id.name()))?;
    Ok((process, config))
}

/// A stage process's `main`: parses the command line (`--stage-args`, or the flags of
/// [`crate::StageArgs`]), builds the stage from its configuration and serves it until
/// SIGINT/SIGTERM.
pub fn run<S: Stage>() -> anyhow::Result<()> {
    let (mut process, config) = start::<S::Config>(S::ID)?;
    let mut stage = S::new(config).with_context(|| format!("{} stage", S::ID.name()))?;
    serve(&mut process, &mut stage)
}

/// A source process's `main` (see [`run`]).
pub fn run_source<S: SourceStage>() -> anyhow::Result<()> {
    let (mut process, config) = start::<S::Config>(S::ID)?;
    let mut source = S::new(config, &process).with_context(|| format!("{} stage", S::ID.name()))?;
    process.run_source(|p| source.produce(p))
}

/// Serves `stage` in `process`: opens its input and output, then for every input frame
/// loans the output, lets the stage fill it and publishes it (a frame the stage fails on is
/// counted as rejected and logged with its name).
pub fn serve<S: Stage>(process: &mut StageProcess, stage: &mut S) -> anyhow::Result<()> {
    let input = S::Input::open(process)?;
    let output = process.output::<<S::Output as Port>::Elem, <S::Output as Port>::Header>(
        S::Output::EDGE,
        stage.output_hint(),
    )?;
    let listeners = S::Input::listeners(&input);
    process.run(&listeners, |process| {
        S::Input::drain(&input, process, &mut |process, frames, received_ns| {
            let upstream = S::Input::frame(&frames);
            let len = match stage.output_len(&frames) {
                Ok(n) => n,
                Err(e) => {
                    tracing::warn!(
                        sequence = upstream.sequence,
                        stem = %upstream.stem(),
                        "frame not processed: {e:#}"
                    );
                    process.stats_mut().rejected += 1;
                    return Ok(());
                }
            };
            output.send_with(process, &upstream, received_ns, len, |h, out| {
                stage.process(frames, h, out).map_err(|e| format!("{e:#}"))
            })?;
            Ok(())
        })
    })
}

/// The buffers of one frame's edges in the offline runner: each stage reads its input from
/// here and leaves its output here.
#[derive(Default)]
pub struct EdgeStore {
    edges: HashMap<Edge, Box<dyn Any>>,
}

impl EdgeStore {
    pub fn put<P: Port>(&mut self, header: P::Header, payload: Vec<P::Elem>) {
        self.edges.insert(P::EDGE, Box::new((header, payload)));
    }

    pub fn get<P: Port>(&self) -> Option<(&P::Header, &[P::Elem])> {
        self.edges
            .get(&P::EDGE)?
            .downcast_ref::<(P::Header, Vec<P::Elem>)>()
            .map(|(h, p)| (h, p.as_slice()))
    }

    /// The edge as a stage's input; an error when no stage has produced it.
    pub fn frame<P: Port>(&self) -> anyhow::Result<Frame<'_, P>> {
        self.get::<P>()
            .map(|(h, p)| Frame::new(h, p))
            .ok_or_else(|| anyhow!("no {} (the stage producing it did not run)", P::EDGE.name()))
    }

    pub fn take<P: Port>(&mut self) -> Option<(P::Header, Vec<P::Elem>)> {
        self.edges
            .remove(&P::EDGE)?
            .downcast::<(P::Header, Vec<P::Elem>)>()
            .ok()
            .map(|b| *b)
    }

    pub fn clear(&mut self) {
        self.edges.clear();
    }
}

/// A stage as the offline runner holds it (a trait object): every [`Stage`] is one.
pub trait OfflineStage {
    fn id(&self) -> StageId;
    /// Runs the stage on the frame in `store`: its input from there, its output put there.
    fn step(&mut self, store: &mut EdgeStore) -> anyhow::Result<()>;
}

impl<S: Stage> OfflineStage for S {
    fn id(&self) -> StageId {
        S::ID
    }

    fn step(&mut self, store: &mut EdgeStore) -> anyhow::Result<()> {
        let (header, payload) = {
            let frames = S::Input::from_store(store)?;
            let mut header = <S::Output as Port>::Header::default();
            *header.frame_mut() = S::Input::frame(&frames);
            let mut payload = vec![Default::default(); self.output_len(&frames)?];
            self.process(frames, &mut header, &mut payload)?;
            (header, payload)
        };
        store.put::<S::Output>(header, payload);
        Ok(())
    }
}
