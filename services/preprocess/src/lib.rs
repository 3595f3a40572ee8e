//! depthflow preprocess stage library.
