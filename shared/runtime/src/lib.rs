//! depthflow stage runtime.
