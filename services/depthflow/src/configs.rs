//! Strict stage configuration. Every `[stage.config]` table of a manifest is parsed against its
//! stage's Config type, and its values checked, before any stage process starts (`up`,
//! `demo`, `bench`) or any frame is read (`process`, `train`, `eval`, `features`): a mistyped
//! key is an error naming the key, the stage and the keys the stage knows, never a library
//! default run in silence. The check lives in the CLI because it links every stage library;
//! the runtime and the contract stay stage-agnostic. The stage processes parse the same
//! tables into the same types (`deny_unknown_fields`), so a stage started by hand is as strict.

use anyhow::{anyhow, bail};
use depthflow_contract::StageId;
use depthflow_runtime::manifest::Manifest;
use serde::de::DeserializeOwned;

/// Parses `table` as stage `stage`'s configuration type `T`, with an error that names the
/// stage, the key and the keys the stage knows.
pub fn parse<T: DeserializeOwned>(stage: StageId, table: &toml::Table) -> anyhow::Result<T> {
    toml::Value::Table(table.clone())
        .try_into::<T>()
        .map_err(|e| explain(stage, table, &e.to_string()))
}

/// Checks one stage's table (keys and values) as the built-in stage program reads it.
pub fn check_stage(stage: StageId, table: &toml::Table) -> anyhow::Result<()> {
    let bad_value = |e: String| anyhow!("stage `{}`: [stage.config]: {e}", stage.name());
    match stage {
        StageId::Ingest => {
            parse::<depthflow_ingest::IngestConfig>(stage, table)?;
        }
        StageId::Preprocess => {
            parse::<depthflow_preprocess::PreprocessConfig>(stage, table)?
                .validate()
                .map_err(|e| bad_value(e.to_string()))?;
        }
        StageId::Segment => {
            parse::<depthflow_segment::SegmentConfig>(stage, table)?
                .validate()
                .map_err(|e| bad_value(e.to_string()))?;
        }
        StageId::Descriptor | StageId::Reduce => {
            parse::<depthflow_model::StageModelConfig>(stage, table)?;
        }
        StageId::Classify => {
            parse::<depthflow_classify::ClassifyConfig>(stage, table)?;
        }
        StageId::External => bail!("stage `external` has no built-in program to check against"),
    }
    Ok(())
}

/// Checks every `[[stage]]` of `m` that runs its built-in program. A stage given a
/// `command` (a swapped-in process) gets its table as it is: only that program knows its
/// keys.
pub fn check_manifest(m: &Manifest) -> anyhow::Result<()> {
    for spec in &m.stages {
        let stage = StageId::from_name(&spec.name)
            .ok_or_else(|| anyhow!("unknown stage `{}`", spec.name))?;
        if spec.command.as_ref().is_some_and(|c| !c.is_empty()) {
            tracing::debug!(
                stage = spec.name,
                "runs its own command: its [stage.config] is handed over unchecked"
            );
            continue;
        }
        check_stage(stage, &spec.config)?;
    }
    check_ros2(m)?;
    Ok(())
}

/// The manifest's `[ros2]` table (the ROS 2 bridge node's), checked in every build and
/// whether or not this run starts the bridge: a typo is an error naming the key (with its
/// table path) and the keys known there.
pub fn check_ros2(m: &Manifest) -> anyhow::Result<depthflow_ros2_bridge::BridgeConfig> {
    let table = m.ros2.as_ref();
    depthflow_ros2_bridge::BridgeConfig::from_table(table).map_err(|e| {
        let Some((key, known)) = unknown_field(&e) else {
            return anyhow!("manifest {e}");
        };
        let path = table
            .and_then(|t| key_path(t, &key))
            .unwrap_or_else(|| key.clone());
        anyhow!(
            "manifest: unknown key `{path}` in [ros2] (known there: {})",
            known.join(", ")
        )
    })
}

/// Turns serde's message into one that names the stage, the key (with its table path when
/// it sits in a nested table) and the keys known where it stands.
fn explain(stage: StageId, table: &toml::Table, msg: &str) -> anyhow::Error {
    let name = stage.name();
    let Some((key, known)) = unknown_field(msg) else {
        return anyhow!("stage `{name}`: [stage.config]: {msg}");
    };
    let path = key_path(table, &key).unwrap_or_else(|| key.clone());
    let known = if known.is_empty() {
        "none".to_string()
    } else {
        known.join(", ")
    };
    anyhow!(
        "stage `{name}`: unknown key `{path}` in [stage.config] (the {name} stage knows: {known})"
    )
}

/// `unknown field `k`, expected one of `a`, `b`` (or `expected `a``, `expected `a` or `b``,
/// `there are no fields`) as (k, [a, b]).
fn unknown_field(msg: &str) -> Option<(String, Vec<String>)> {
    let rest = &msg[msg.find("unknown field `")? + "unknown field `".len()..];
    let end = rest.find('`')?;
    let key = rest[..end].to_string();
    let tail = &rest[end + 1..];
    let list = match tail.find("expected ") {
        Some(i) => &tail[i + "expected ".len()..],
        None => "",
    };
    let list = list.strip_prefix("one of ").unwrap_or(list);
    // Backquoted names only: the list ends at the message's end or a newline.
    let list = list.lines().next().unwrap_or("");
    let known = list
        .split('`')
        .skip(1)
        .step_by(2)
        .map(str::to_string)
        .collect();
    Some((key, known))
}

/// The dotted path of the first key named `key` in `table` (depth first, in key order).
fn key_path(table: &toml::Table, key: &str) -> Option<String> {
    if table.contains_key(key) {
        return Some(key.to_string());
    }
    table.iter().find_map(|(k, v)| match v {
        toml::Value::Table(t) => key_path(t, key).map(|p| format!("{k}.{p}")),
        _ => None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table(text: &str) -> toml::Table {
        toml::from_str(text).unwrap()
    }

    #[test]
    fn a_mistyped_key_names_the_key_the_stage_and_the_known_keys() {
        let e = check_stage(StageId::Preprocess, &table("hole_fil = \"none\""))
            .unwrap_err()
            .to_string();
        assert!(e.contains("unknown key `hole_fil`"), "{e}");
        assert!(e.contains("stage `preprocess`"), "{e}");
        for k in [
            "hole_fill",
            "cutoff",
            "cutoff_mode",
            "max_fill_iterations",
            "pad",
        ] {
            assert!(e.contains(k), "{k} missing: {e}");
        }
        let e = check_stage(StageId::Segment, &table("max_plane = 3"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("`max_plane`") && e.contains("max_planes"), "{e}");
        // Ingest's table holds its source options (`up` fills them from its flags).
        let e = check_stage(StageId::Ingest, &table("rat = 30"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("`rat`") && e.contains("rate") && e.contains("source"),
            "{e}"
        );
        let e = check_stage(StageId::Classify, &table("modle = \"m.dfm\""))
            .unwrap_err()
            .to_string();
        assert!(e.contains("`modle`") && e.contains("knows: model"), "{e}");
    }

    #[test]
    fn good_tables_pass_and_bad_values_fail() {
        check_stage(
            StageId::Preprocess,
            &table("hole_fill = \"none\"\ncutoff = 1.0"),
        )
        .unwrap();
        check_stage(StageId::Segment, &table("max_planes = 3")).unwrap();
        check_stage(StageId::Ingest, &toml::Table::new()).unwrap();
        check_stage(StageId::Ingest, &table("rate = 30\nloop = true")).unwrap();
        check_stage(StageId::Reduce, &table("model = \"m.dfm\"")).unwrap();
        let e = check_stage(StageId::Preprocess, &table("cutoff = -1.0"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("stage `preprocess`") && e.contains("cutoff"),
            "{e}"
        );
        let e = check_stage(StageId::Preprocess, &table("hole_fill = \"nope\""))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("stage `preprocess`") && e.contains("nope"),
            "{e}"
        );
    }

    #[test]
    fn nested_keys_are_named_with_their_path() {
        let t = table("[a]\n[a.b]\nzz = 1");
        assert_eq!(key_path(&t, "zz").as_deref(), Some("a.b.zz"));
        assert_eq!(
            unknown_field("unknown field `x`, expected `a` or `b`"),
            Some(("x".into(), vec!["a".into(), "b".into()]))
        );
        assert_eq!(
            unknown_field("unknown field `x`, there are no fields"),
            Some(("x".into(), vec![]))
        );
    }

    #[test]
    fn the_shipped_manifests_pass_and_a_typo_in_one_fails() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/pipelines");
        for name in ["default.toml", "live.toml", "replicas.toml"] {
            let m = Manifest::load(&dir.join(name)).unwrap();
            check_manifest(&m).unwrap_or_else(|e| panic!("{name}: {e:#}"));
        }
        let text = std::fs::read_to_string(dir.join("default.toml"))
            .unwrap()
            .replace(
                "name = \"preprocess\"\n",
                "name = \"preprocess\"\n[stage.config]\nhole_fil = \"none\"\n",
            );
        let e = check_manifest(&Manifest::parse(&text).unwrap())
            .unwrap_err()
            .to_string();
        assert!(e.contains("`hole_fil`") && e.contains("preprocess"), "{e}");
        // A swapped-in program's table is its own business.
        let text = "[pipeline]\n[[stage]]\nname = \"ingest\"\ncommand = [\"my-source\"]\n\
                    [stage.config]\nanything = 1\n";
        check_manifest(&Manifest::parse(text).unwrap()).unwrap();
    }

    #[test]
    fn the_training_config_and_its_nested_tables_deny_unknown_keys() {
        use crate::learn::TrainConfig;
        let ok: TrainConfig = toml::from_str(
            "seed = 3\n[descriptor]\ncodebook_size = 50\n[descriptor.families]\nkpca = false\n\
             [isomap]\nk = 8\n[classifier.ksp]\nepochs = 4\nkernel = { rbf = { gamma = 0.5 } }\n\
             [background]\nenabled = false\n[sizes]\nbelow = 2.0\n",
        )
        .unwrap();
        assert_eq!(ok.descriptor.codebook_size, 50);
        for (text, key) in [
            ("sed = 3", "sed"),
            ("[descriptor]\ncodebok_size = 50", "codebok_size"),
            ("[descriptor.families]\nkcpa = false", "kcpa"),
            ("[isomap]\nkk = 8", "kk"),
            ("[classifier]\nrejct_threshold = 0.1", "rejct_threshold"),
            ("[classifier.ksp]\nepoch = 4", "epoch"),
            ("[classifier.svm]\ncc = 1.0", "cc"),
            ("[classifier.rf]\ntrees = 9", "trees"),
            ("[classifier.mlp]\nhiden = 9", "hiden"),
            (
                "[classifier.ksp]\nkernel = { rbf = { gama = 0.5 } }",
                "gama",
            ),
            ("[background]\nenable = true", "enable"),
            ("[sizes]\nbellow = 1.0", "bellow"),
        ] {
            let e = toml::from_str::<TrainConfig>(text).unwrap_err().to_string();
            let named = e.contains(&format!("unknown field `{key}`"))
                || e.contains(&format!("unexpected keys in table: {key}"));
            assert!(named, "{text}: {e}");
        }
    }
}
