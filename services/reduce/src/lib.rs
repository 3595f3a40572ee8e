//! depthflow reduce stage library.
