//! The model file: one versioned artifact holding everything prediction needs.
//!
//! Layout (all integers little endian):
//!
//! | offset | size | field                                     |
//! |--------|------|-------------------------------------------|
//! | 0      | 8    | magic `b"DFMODEL\0"`                      |
//! | 8      | 4    | format version (u32)                      |
//! | 12     | 8    | payload length (u64)                      |
//! | 20     | 4    | CRC-32 of the payload                     |
//! | 24     | n    | payload: [`Model`] as bincode 2 (serde, `config::standard()`) |
//!
//! The CRC is not in the brief; it turns flipped bytes, which bincode would often decode
//! into plausible but wrong numbers, into a clear "checksum mismatch" error.
//! Everything is validated on load (sizes, magic, version, checksum, decode limit, then
//! dimensions and finiteness of every part) and errors name the file and the reason.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::Serialize;
use serde::de::DeserializeOwned;

/// What the model file needs to know of its embedding part (Isomap) to check it.
pub trait EmbeddingPart {
    /// Input dimension (the descriptor length).
    fn input_dim(&self) -> usize;
    /// Output dimension (the classifier's input).
    fn output_dim(&self) -> usize;
    /// Internal consistency; the reason when invalid.
    fn check(&self) -> Result<(), String>;
}

/// What the model file needs to know of its classifier part to check it.
pub trait ClassifierPart {
    fn input_dim(&self) -> usize;
    fn classes(&self) -> usize;
    fn check(&self) -> Result<(), String>;
}

/// First eight bytes of every model file.
pub const MAGIC: [u8; 8] = *b"DFMODEL\0";
/// Format version written by this build (the only one it reads). 2: the Isomap part has
/// pass-through indices. 3: the descriptor's position and spin bases are built separable
/// (every patch descriptor changes, so codebooks learned before do not fit). 4: the Isomap
/// part has a novelty radius. 5: the descriptor configuration has `border_px`. 6: the
/// descriptor configuration has `curvature` (two more global values in the shape block).
/// 7: the gated classifier's background gate is optional and it has the classes' size
/// ranges. 8: the gated classifier has the score calibration. 9: the descriptor
/// configuration has `max_pixels` (large segments described on a coarser lattice).
pub const FORMAT_VERSION: u32 = 9;
/// Largest model file accepted (also the bincode decode limit).
pub const MAX_MODEL_BYTES: usize = 512 * 1024 * 1024;
const HEADER_LEN: usize = 24;
const MEMORY: &str = "<memory>";

/// Errors of saving and loading model files. `file` is the path, or `<memory>`.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// Reading or writing failed.
    #[error("model file {file}: {source}")]
    Io {
        /// File concerned.
        file: String,
        /// Underlying error.
        #[source]
        source: std::io::Error,
    },
    /// Larger than [`MAX_MODEL_BYTES`].
    #[error("model file {file}: {size} bytes exceeds the limit of {max} bytes")]
    TooLarge {
        /// File concerned.
        file: String,
        /// Its size.
        size: u64,
        /// The limit.
        max: u64,
    },
    /// Shorter (or longer) than its header says.
    #[error("model file {file}: truncated or padded: expected {expected} bytes, found {found}")]
    Truncated {
        /// File concerned.
        file: String,
        /// Size implied by the header.
        expected: u64,
        /// Actual size.
        found: u64,
    },
    /// Does not start with [`MAGIC`].
    #[error("model file {file}: not a depthflow model (bad magic bytes)")]
    BadMagic {
        /// File concerned.
        file: String,
    },
    /// Version other than [`FORMAT_VERSION`].
    #[error(
        "model file {file}: format version {found} is {}, this build reads version {supported}",
        if *found > *supported { "newer than this build" } else { "older and no longer supported" }
    )]
    UnsupportedVersion {
        /// File concerned.
        file: String,
        /// Version in the file.
        found: u32,
        /// Version this build reads.
        supported: u32,
    },
    /// Payload checksum mismatch.
    #[error(
        "model file {file}: checksum mismatch (stored {stored:08x}, computed {computed:08x}): file is corrupt"
    )]
    Checksum {
        /// File concerned.
        file: String,
        /// CRC in the header.
        stored: u32,
        /// CRC of the payload.
        computed: u32,
    },
    /// bincode could not decode the payload.
    #[error("model file {file}: cannot decode payload: {reason}")]
    Decode {
        /// File concerned.
        file: String,
        /// Decoder message.
        reason: String,
    },
    /// bincode could not encode the model.
    #[error("cannot encode model: {0}")]
    Encode(String),
    /// Decoded, but inconsistent.
    #[error("model file {file}: invalid model: {reason}")]
    Invalid {
        /// File concerned.
        file: String,
        /// What is wrong.
        reason: String,
    },
}

/// How a model was produced (for reproducibility and reports).
#[derive(serde::Serialize, serde::Deserialize, Debug, Clone, Default, PartialEq)]
pub struct TrainingInfo {
    /// Command line that produced the model.
    pub command: String,
    /// Full configuration text (e.g. the TOML used).
    pub config: String,
    /// Dataset names or paths.
    pub datasets: Vec<String>,
    /// Training samples per class (same order as `class_names`; may be empty).
    pub class_counts: Vec<u64>,
    /// Total training samples.
    pub n_samples: u64,
    /// Master seed.
    pub seed: u64,
    /// Seconds since the Unix epoch at training time.
    pub created_unix: u64,
    /// Free-form key/value notes (e.g. cross-validation accuracy).
    pub notes: Vec<(String, String)>,
}

/// Everything needed to classify segments: descriptor parameters `D`, embedding `I`
/// (Isomap), classifier `K`. Generic so that this crate sits below the stage crates: each
/// stage process decodes the one concrete type without a dependency cycle between them.
#[derive(serde::Serialize, serde::Deserialize, Debug, Clone)]
pub struct Model<D, I, K> {
    /// Producer, e.g. "depthflow 0.1.0".
    pub created_by: String,
    /// How it was trained (the configuration text is in `training.config`).
    pub training: TrainingInfo,
    /// One name per class; class `i` of the classifier is `class_names[i]`.
    pub class_names: Vec<String>,
    /// Descriptor vector layout: (family, start, len) per descriptor family.
    pub layout: Vec<(u32, u32, u32)>,
    /// The descriptor stage's model (configuration + codebooks).
    pub descriptor: D,
    /// Dimensionality reduction from descriptor to classifier features.
    pub isomap: I,
    /// The classifier.
    pub classifier: K,
}

fn io_err(file: &Path, source: std::io::Error) -> ModelError {
    ModelError::Io {
        file: file.display().to_string(),
        source,
    }
}

fn bincode_config() -> impl bincode::config::Config {
    bincode::config::standard().with_limit::<MAX_MODEL_BYTES>()
}

impl<D, I, K> Model<D, I, K>
where
    D: Serialize + DeserializeOwned,
    I: Serialize + DeserializeOwned + EmbeddingPart,
    K: Serialize + DeserializeOwned + ClassifierPart,
{
    /// Checks that all parts agree (run by every load; `file` names the source in errors).
    pub fn validate(&self, file: &str) -> Result<(), ModelError> {
        let invalid = |reason: String| {
            Err(ModelError::Invalid {
                file: file.to_string(),
                reason,
            })
        };
        let n = self.class_names.len();
        if n == 0 {
            return invalid("no class names".into());
        }
        if let Some(i) = self.class_names.iter().position(|s| s.trim().is_empty()) {
            return invalid(format!("class name {i} is empty"));
        }
        if let Err(e) = self.isomap.check() {
            return invalid(format!("isomap: {e}"));
        }
        if let Err(e) = self.classifier.check() {
            return invalid(e);
        }
        if self.classifier.classes() != n {
            return invalid(format!(
                "classifier has {} classes but there are {n} class names",
                self.classifier.classes()
            ));
        }
        if self.isomap.output_dim() != self.classifier.input_dim() {
            return invalid(format!(
                "isomap gives {} components but the classifier expects {} inputs",
                self.isomap.output_dim(),
                self.classifier.input_dim()
            ));
        }
        if !self.training.class_counts.is_empty() && self.training.class_counts.len() != n {
            return invalid(format!(
                "{} class counts for {n} classes",
                self.training.class_counts.len()
            ));
        }
        if !self.layout.is_empty() {
            let mut ranges: Vec<(u64, u64)> = self
                .layout
                .iter()
                .map(|&(_, s, l)| (u64::from(s), u64::from(s) + u64::from(l)))
                .collect();
            ranges.sort_unstable();
            let mut prev_end = 0u64;
            let mut total = 0u64;
            for &(s, e) in &ranges {
                if s < prev_end {
                    return invalid(format!("descriptor layout ranges overlap at {s}"));
                }
                prev_end = e;
                total += e - s;
            }
            let dim = self.isomap.input_dim() as u64;
            if prev_end > dim || total != dim {
                return invalid(format!(
                    "descriptor layout covers {total} values up to {prev_end}, isomap input dim is {dim}"
                ));
            }
        }
        Ok(())
    }

    /// Serialises to the file format (header + payload).
    pub fn to_bytes(&self) -> Result<Vec<u8>, ModelError> {
        let enc = |v: &dyn erased::Encode| v.encode();
        let parts = Parts {
            meta: Meta {
                created_by: self.created_by.clone(),
                training: self.training.clone(),
                class_names: self.class_names.clone(),
                layout: self.layout.clone(),
            },
            descriptor: enc(&self.descriptor)?,
            isomap: enc(&self.isomap)?,
            classifier: enc(&self.classifier)?,
        };
        let payload = bincode::serde::encode_to_vec(&parts, bincode_config())
            .map_err(|e| ModelError::Encode(e.to_string()))?;
        if payload.len() + HEADER_LEN > MAX_MODEL_BYTES {
            return Err(ModelError::TooLarge {
                file: MEMORY.into(),
                size: (payload.len() + HEADER_LEN) as u64,
                max: MAX_MODEL_BYTES as u64,
            });
        }
        let mut out = Vec::with_capacity(HEADER_LEN + payload.len());
        out.extend_from_slice(&MAGIC);
        out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
        out.extend_from_slice(&crc32fast::hash(&payload).to_le_bytes());
        out.extend_from_slice(&payload);
        Ok(out)
    }

    /// Parses and validates the file format; `file` names the source in errors.
    pub fn from_bytes_named(bytes: &[u8], file: &str) -> Result<Self, ModelError> {
        let parts = Parts::from_bytes_named(bytes, file)?;
        let model = Model {
            created_by: parts.meta.created_by.clone(),
            training: parts.meta.training.clone(),
            class_names: parts.meta.class_names.clone(),
            layout: parts.meta.layout.clone(),
            descriptor: decode_part(&parts.descriptor, file, "descriptor")?,
            isomap: decode_part(&parts.isomap, file, "isomap")?,
            classifier: decode_part(&parts.classifier, file, "classifier")?,
        };
        model.validate(file)?;
        Ok(model)
    }

    /// [`Self::from_bytes_named`] with the source named `<memory>`.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, ModelError> {
        Self::from_bytes_named(bytes, MEMORY)
    }

    /// Writes atomically: a temporary file in the same directory, fsync, then rename.
    pub fn save(&self, path: &Path) -> Result<(), ModelError> {
        self.validate(&path.display().to_string())?;
        let bytes = self.to_bytes()?;
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "model".into());
        let tmp: PathBuf = path.with_file_name(format!(".{name}.tmp.{}", std::process::id()));
        let write = || -> std::io::Result<()> {
            let mut f = fs::File::create(&tmp)?;
            f.write_all(&bytes)?;
            f.sync_all()?;
            fs::rename(&tmp, path)
        };
        write().map_err(|e| {
            let _ = fs::remove_file(&tmp);
            io_err(path, e)
        })
    }

    /// Reads and validates a model file (size checked before reading).
    pub fn load(path: &Path) -> Result<Self, ModelError> {
        let meta = fs::metadata(path).map_err(|e| io_err(path, e))?;
        if meta.len() > MAX_MODEL_BYTES as u64 {
            return Err(ModelError::TooLarge {
                file: path.display().to_string(),
                size: meta.len(),
                max: MAX_MODEL_BYTES as u64,
            });
        }
        let bytes = fs::read(path).map_err(|e| io_err(path, e))?;
        Self::from_bytes_named(&bytes, &path.display().to_string())
    }

    /// [`Self::load`] plus a check of the descriptor part (whose crate knows what is valid);
    /// `check` returns the reason it is invalid.
    pub fn load_with(
        path: &Path,
        check: impl FnOnce(&D) -> Result<(), String>,
    ) -> Result<Self, ModelError> {
        let m = Self::load(path)?;
        check(&m.descriptor).map_err(|reason| ModelError::Invalid {
            file: path.display().to_string(),
            reason: format!("descriptor: {reason}"),
        })?;
        Ok(m)
    }
}

/// Stage configuration of descriptor, reduce and classify: where the model is.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StageModelConfig {
    /// Model file (`depthflow train --out`); the launcher fills it from the manifest or
    /// `--model`.
    pub model: Option<PathBuf>,
}

impl StageModelConfig {
    pub fn load<D, I, K>(&self) -> Result<Model<D, I, K>, ModelError>
    where
        D: Serialize + DeserializeOwned,
        I: Serialize + DeserializeOwned + EmbeddingPart,
        K: Serialize + DeserializeOwned + ClassifierPart,
    {
        let path = self.model.as_ref().ok_or_else(|| ModelError::Invalid {
            file: "(none)".into(),
            reason: "no model: set `model = \"FILE\"` in the stage config or pass --model".into(),
        })?;
        Model::load(path)
    }
}

/// The parts a model file holds, each encoded on its own so that a stage process decodes
/// only its part (the descriptor stage needs no classifier type, and so on): the stage crates
/// then need not depend on each other.
#[derive(serde::Serialize, serde::Deserialize, Debug, Clone)]
pub struct Meta {
    pub created_by: String,
    pub training: TrainingInfo,
    pub class_names: Vec<String>,
    pub layout: Vec<(u32, u32, u32)>,
}

#[derive(serde::Serialize, serde::Deserialize)]
struct Parts {
    meta: Meta,
    descriptor: Vec<u8>,
    isomap: Vec<u8>,
    classifier: Vec<u8>,
}

mod erased {
    use super::ModelError;
    pub trait Encode {
        fn encode(&self) -> Result<Vec<u8>, ModelError>;
    }
    impl<T: serde::Serialize> Encode for T {
        fn encode(&self) -> Result<Vec<u8>, ModelError> {
            bincode::serde::encode_to_vec(self, super::bincode_config())
                .map_err(|e| ModelError::Encode(e.to_string()))
        }
    }
}

fn decode_part<T: DeserializeOwned>(bytes: &[u8], file: &str, what: &str) -> Result<T, ModelError> {
    let (v, used): (T, usize) = bincode::serde::decode_from_slice(bytes, bincode_config())
        .map_err(|e| ModelError::Decode {
            file: file.to_string(),
            reason: format!("{what}: {e}"),
        })?;
    if used != bytes.len() {
        return Err(ModelError::Decode {
            file: file.to_string(),
            reason: format!("{what}: {} trailing bytes", bytes.len() - used),
        });
    }
    Ok(v)
}

impl Parts {
    fn from_bytes_named(bytes: &[u8], file: &str) -> Result<Parts, ModelError> {
        let f = || file.to_string();
        if bytes.len() > MAX_MODEL_BYTES {
            return Err(ModelError::TooLarge {
                file: f(),
                size: bytes.len() as u64,
                max: MAX_MODEL_BYTES as u64,
            });
        }
        if bytes.len() < MAGIC.len() || bytes[..MAGIC.len()] != MAGIC {
            return Err(ModelError::BadMagic { file: f() });
        }
        let Some(header) = bytes.get(..HEADER_LEN) else {
            return Err(ModelError::Truncated {
                file: f(),
                expected: HEADER_LEN as u64,
                found: bytes.len() as u64,
            });
        };
        let u32_at = |o: usize| {
            let mut b = [0u8; 4];
            b.copy_from_slice(&header[o..o + 4]);
            u32::from_le_bytes(b)
        };
        let version = u32_at(8);
        if version != FORMAT_VERSION {
            return Err(ModelError::UnsupportedVersion {
                file: f(),
                found: version,
                supported: FORMAT_VERSION,
            });
        }
        let mut lb = [0u8; 8];
        lb.copy_from_slice(&header[12..20]);
        let len = u64::from_le_bytes(lb);
        let stored = u32_at(20);
        let payload = &bytes[HEADER_LEN..];
        if payload.len() as u64 != len {
            return Err(ModelError::Truncated {
                file: f(),
                expected: (HEADER_LEN as u64).saturating_add(len),
                found: bytes.len() as u64,
            });
        }
        let computed = crc32fast::hash(payload);
        if computed != stored {
            return Err(ModelError::Checksum {
                file: f(),
                stored,
                computed,
            });
        }
        let parts: Parts = decode_part(payload, file, "model")?;
        if parts.meta.class_names.is_empty() {
            return Err(ModelError::Invalid {
                file: f(),
                reason: "no class names".into(),
            });
        }
        Ok(parts)
    }

    fn read(path: &Path) -> Result<Parts, ModelError> {
        let meta = fs::metadata(path).map_err(|e| io_err(path, e))?;
        if meta.len() > MAX_MODEL_BYTES as u64 {
            return Err(ModelError::TooLarge {
                file: path.display().to_string(),
                size: meta.len(),
                max: MAX_MODEL_BYTES as u64,
            });
        }
        let bytes = fs::read(path).map_err(|e| io_err(path, e))?;
        Parts::from_bytes_named(&bytes, &path.display().to_string())
    }
}

/// Which part of a model file a stage needs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Part {
    Descriptor,
    Isomap,
    Classifier,
}

/// Reads one part of a model file (the file's header, checksum and metadata are checked;
/// the caller checks the part itself). Returns the metadata and the part.
pub fn load_part<T: DeserializeOwned>(path: &Path, part: Part) -> Result<(Meta, T), ModelError> {
    let parts = Parts::read(path)?;
    let file = path.display().to_string();
    let v = match part {
        Part::Descriptor => decode_part(&parts.descriptor, &file, "descriptor")?,
        Part::Isomap => decode_part(&parts.isomap, &file, "isomap")?,
        Part::Classifier => decode_part(&parts.classifier, &file, "classifier")?,
    };
    Ok((parts.meta, v))
}

impl StageModelConfig {
    /// The path, or a clear error naming what is missing.
    pub fn path(&self) -> Result<&Path, ModelError> {
        self.model.as_deref().ok_or_else(|| ModelError::Invalid {
            file: "(none)".into(),
            reason: "no model: set `model = \"FILE\"` in the stage config or pass --model".into(),
        })
    }

    /// One part of the configured model.
    pub fn load_part<T: DeserializeOwned>(&self, part: Part) -> Result<(Meta, T), ModelError> {
        load_part(self.path()?, part)
    }
}
