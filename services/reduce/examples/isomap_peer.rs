//! Writes the benchmark data as .npy files and times the Rust fit and per-vector embedding,
//! for `benches/peers/sklearn_isomap.py`. Usage:
//! `isomap_peer OUT_DIR [n] [dim] [k] [components] [landmarks]`; prints one JSON line.

use depthflow_reduce::synthetic::noisy_roll;
use depthflow_reduce::{IsomapConfig, LandmarkIsomap};
use std::io::Write;
use std::path::Path;
use std::time::Instant;

/// Minimal .npy (format 1.0) writer for a little-endian f32 matrix.
fn write_npy(path: &Path, data: &[f32], rows: usize, cols: usize) -> anyhow::Result<()> {
    let mut header =
        format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({rows}, {cols}), }}");
    // Magic (6) + version (2) + header length (2) + header + '\n' is a multiple of 64.
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    f.write_all(b"\x93NUMPY\x01\x00")?;
    f.write_all(&u16::try_from(header.len())?.to_le_bytes())?;
    f.write_all(header.as_bytes())?;
    for v in data {
        f.write_all(&v.to_le_bytes())?;
    }
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let out = Path::new(args.get(1).map(String::as_str).unwrap_or("."));
    let num = |i: usize, d: usize| -> anyhow::Result<usize> {
        Ok(match args.get(i) {
            Some(s) => s.parse()?,
            None => d,
        })
    };
    let (n, dim, k, components, landmarks) = (
        num(2, 4000)?,
        num(3, 1000)?,
        num(4, 10)?,
        num(5, 2)?,
        num(6, 256)?,
    );
    let nq = 500;
    let (data, intr) = noisy_roll(n, dim, 0.1, 1);
    let (queries, qintr) = noisy_roll(nq, dim, 0.1, 2);
    std::fs::create_dir_all(out)?;
    write_npy(&out.join("train.npy"), &data, n, dim)?;
    write_npy(&out.join("train_intrinsic.npy"), &intr, n, 2)?;
    write_npy(&out.join("queries.npy"), &queries, nq, dim)?;
    write_npy(&out.join("queries_intrinsic.npy"), &qintr, nq, 2)?;

    let cfg = IsomapConfig {
        k,
        components,
        landmarks,
        ..IsomapConfig::default()
    };
    let t0 = Instant::now();
    let (model, emb) = LandmarkIsomap::fit(&data, dim, &cfg)?;
    let fit_s = t0.elapsed().as_secs_f64();
    let mut qemb = vec![0f32; nq * components];
    let t1 = Instant::now();
    for (x, o) in queries
        .chunks_exact(dim)
        .zip(qemb.chunks_exact_mut(components))
    {
        model.transform_into(x, o)?;
    }
    let per_vec_us = t1.elapsed().as_secs_f64() * 1e6 / nq as f64;
    write_npy(&out.join("rust_embedding.npy"), &emb, n, components)?;
    write_npy(&out.join("rust_query_embedding.npy"), &qemb, nq, components)?;
    println!(
        "{{\"n\": {n}, \"dim\": {dim}, \"k\": {k}, \"components\": {components}, \
         \"landmarks\": {landmarks}, \"fit_s\": {fit_s:.6}, \"transform_us\": {per_vec_us:.3}}}"
    );
    Ok(())
}
