//! Typed edges: which service, which payload element, which header. A stage names its input
//! and output by these markers; the runtime opens the matching iceoryx2 services live and
//! keeps the matching buffers offline.

use depthflow_contract::{
    Detection, DetectionsHeader, Edge, EdgeHeader, FrameHeader, GroundTruthHeader, SegmentsHeader,
    VectorsHeader,
};
use iceoryx2::prelude::ZeroCopySend;
use std::fmt::Debug;

/// One edge of the graph as a type: the service it is, the element its payload is a slice of
/// and the header its samples begin with.
pub trait Port: 'static {
    const EDGE: Edge;
    type Elem: Debug + ZeroCopySend + Default + Copy + 'static;
    type Header: EdgeHeader + Default;
}

macro_rules! port {
    ($(#[$doc:meta])* $name:ident, $edge:ident, $elem:ty, $header:ty) => {
        $(#[$doc])*
        #[derive(Debug, Clone, Copy)]
        pub struct $name;
        impl Port for $name {
            const EDGE: Edge = Edge::$edge;
            type Elem = $elem;
            type Header = $header;
        }
    };
}

port!(
    /// `[u16]` depth counts from the source.
    RawDepth, RawDepth, u16, FrameHeader
);
port!(
    /// `[u16]` depth counts after preprocessing.
    CleanDepth, CleanDepth, u16, FrameHeader
);
port!(
    /// `[u16]` label image and the segment table.
    Segments, Segments, u16, SegmentsHeader
);
port!(
    /// `[f32]` one descriptor per object segment.
    Descriptors, Descriptors, f32, VectorsHeader
);
port!(
    /// `[f32]` one embedding per object segment.
    Embeddings, Embeddings, f32, VectorsHeader
);
port!(
    /// `[Detection]` class, score, box, centroid per object segment.
    Detections, Detections, Detection, DetectionsHeader
);
port!(
    /// `[u16]` ground-truth instance image of synthetic frames (a side service).
    GroundTruth, GroundTruth, u16, GroundTruthHeader
);

/// One frame of an edge as a stage sees it: header and payload, in shared memory (live) or
/// in the offline runner's buffers. Both are validated before a stage gets them
/// ([`EdgeHeader::validate`]).
pub struct Frame<'a, P: Port> {
    pub header: &'a P::Header,
    pub payload: &'a [P::Elem],
}

impl<P: Port> Clone for Frame<'_, P> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<P: Port> Copy for Frame<'_, P> {}

impl<'a, P: Port> Frame<'a, P> {
    pub fn new(header: &'a P::Header, payload: &'a [P::Elem]) -> Self {
        Frame { header, payload }
    }

    /// The frame header every edge's header begins with.
    pub fn frame(&self) -> &'a FrameHeader {
        self.header.frame()
    }
}
