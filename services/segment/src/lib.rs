//! depthflow segment stage library.
