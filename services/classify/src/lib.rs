//! depthflow classify stage library.
