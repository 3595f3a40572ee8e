//! depthflow descriptor stage library.
