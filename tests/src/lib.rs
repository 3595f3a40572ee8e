//! Multi-process tests live in `tests/tests/`. The library holds the fuzz harnesses shared by
//! the `fuzz/` crate (cargo-fuzz) and the property tests (`tests/tests/properties.rs`).

pub mod fuzz;
