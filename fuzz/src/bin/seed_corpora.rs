//! Writes the starting corpora: `seed_corpora CORPUS_DIR [MODEL_FILE]` puts the generated
//! seeds of every target in `CORPUS_DIR/<target>/`, real files from `$DEPTHFLOW_DATA` (default
//! `../shared/data` beside the checkout) when it is there, and the model file, if given, in
//! the model target's corpus. Nothing here is committed: the corpora are built at run time.

fn main() -> std::io::Result<()> {
    let mut args = std::env::args_os().skip(1);
    let root = std::path::PathBuf::from(args.next().unwrap_or_else(|| "corpus".into()));
    let model = args.next().map(std::path::PathBuf::from);
    let data = std::env::var_os("DEPTHFLOW_DATA")
        .map(std::path::PathBuf::from)
        .or_else(|| {
            let d = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data");
            d.is_dir().then_some(d)
        });
    match &data {
        Some(d) => eprintln!("real files from {}", d.display()),
        None => eprintln!("no data folder: generated seeds only"),
    }
    depthflow_tests::fuzz::write_seeds(&root, data.as_deref(), model.as_deref())?;
    eprintln!("corpora in {}", root.display());
    Ok(())
}
