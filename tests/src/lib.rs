//! Multi-process tests live in `tests/tests/`.
