//! Random-forest baseline (the paper's third experiment), trained with smartcore.
//!
//! smartcore's `RandomForestClassifier` only returns the winning class (no votes) and its
//! trees panic on malformed node indices. So after training we copy the fitted trees out of
//! its serde representation into plain node arrays that we validate (children must point
//! forward, so traversal always ends) and evaluate ourselves with the same rule
//! (`x[f] <= threshold` goes to the "true" child). Scores are tree-vote fractions; ties go to
//! the lowest class index (smartcore's `which_max` does the same).

use serde::{Deserialize, Serialize};
use smartcore::ensemble::random_forest_classifier::{
    RandomForestClassifier, RandomForestClassifierParameters,
};
use smartcore::linalg::basic::matrix::DenseMatrix;

use crate::ClassifyError;

/// Random-forest hyper-parameters.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct RfConfig {
    /// Number of trees.
    pub n_trees: u16,
    /// Maximum depth (0 = unlimited).
    pub max_depth: u16,
    /// Minimum samples per leaf.
    pub min_samples_leaf: usize,
    /// Minimum samples to split a node.
    pub min_samples_split: usize,
    /// Features tried per split (0 = `sqrt(dim)`).
    pub mtry: usize,
    /// Seed for bootstrap and feature sampling.
    pub seed: u64,
}

impl Default for RfConfig {
    fn default() -> Self {
        Self {
            n_trees: 100,
            max_depth: 0,
            min_samples_leaf: 1,
            min_samples_split: 2,
            mtry: 0,
            seed: 0x5eed,
        }
    }
}

/// One node; a leaf when `true_child == 0` (the root is never a child).
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
pub struct RfNode {
    /// Class (our index) output at a leaf.
    pub class: u32,
    /// Feature tested.
    pub feature: u32,
    /// Go to `true_child` when `x[feature] <= threshold`.
    pub threshold: f64,
    /// Child index for the "≤" branch, 0 for leaves.
    pub true_child: u32,
    /// Child index for the ">" branch, 0 for leaves.
    pub false_child: u32,
}

/// A trained forest.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Rf {
    /// Configuration used.
    pub config: RfConfig,
    /// Input dimension.
    pub dim: usize,
    /// Number of classes.
    pub n_classes: usize,
    /// Trees as node arrays, root at index 0.
    pub trees: Vec<Vec<RfNode>>,
    /// Best score below this gives class -1 (set by [`crate::Classifier`]).
    pub reject_threshold: f32,
}

#[derive(Deserialize)]
struct ForestParts {
    trees: Option<Vec<TreeParts>>,
}

#[derive(Deserialize)]
struct TreeParts {
    nodes: Vec<NodeParts>,
    classes: Vec<i32>,
}

#[derive(Deserialize)]
struct NodeParts {
    output: usize,
    split_feature: usize,
    split_value: Option<f64>,
    true_child: Option<usize>,
    false_child: Option<usize>,
}

fn backend(m: String) -> ClassifyError {
    ClassifyError::Backend(m)
}

impl Rf {
    /// Trains the forest (trees are scale invariant, so no standardisation).
    pub(crate) fn train(
        x: &[f32],
        dim: usize,
        y: &[usize],
        n_classes: usize,
        config: &RfConfig,
        progress: &mut dyn FnMut(usize, usize),
    ) -> Result<Self, ClassifyError> {
        if config.n_trees == 0 {
            return Err(ClassifyError::InvalidConfig(
                "rf.n_trees must be > 0".into(),
            ));
        }
        progress(0, 1);
        let n = y.len();
        let xm = DenseMatrix::new(n, dim, x.iter().map(|&v| f64::from(v)).collect(), false)
            .map_err(|e| backend(format!("rf matrix: {e}")))?;
        let labels: Vec<i32> = y.iter().map(|&c| c as i32).collect();
        let params = RandomForestClassifierParameters {
            max_depth: (config.max_depth > 0).then_some(config.max_depth),
            min_samples_leaf: config.min_samples_leaf.max(1),
            min_samples_split: config.min_samples_split.max(2),
            n_trees: config.n_trees,
            m: (config.mtry > 0).then_some(config.mtry.min(dim)),
            keep_samples: false,
            seed: config.seed,
            ..Default::default()
        };
        let forest: RandomForestClassifier<f64, i32, DenseMatrix<f64>, Vec<i32>> =
            RandomForestClassifier::fit(&xm, &labels, params)
                .map_err(|e| backend(format!("rf fit: {e}")))?;
        let parts: ForestParts = serde_json::to_value(&forest)
            .and_then(serde_json::from_value)
            .map_err(|e| backend(format!("reading smartcore forest: {e}")))?;
        let trees_in = parts
            .trees
            .ok_or_else(|| backend("smartcore returned an unfitted forest".into()))?;
        let mut trees = Vec::with_capacity(trees_in.len());
        for (ti, t) in trees_in.into_iter().enumerate() {
            let mut nodes = Vec::with_capacity(t.nodes.len());
            for (ni, nd) in t.nodes.iter().enumerate() {
                let class = *t.classes.get(nd.output).ok_or_else(|| {
                    backend(format!(
                        "tree {ti} node {ni}: output {} out of range",
                        nd.output
                    ))
                })?;
                let (tc, fc) = match (nd.true_child, nd.false_child) {
                    (Some(a), Some(b)) => (a as u32, b as u32),
                    _ => (0, 0),
                };
                nodes.push(RfNode {
                    class: class as u32,
                    feature: nd.split_feature as u32,
                    // smartcore compares against NaN when a split has no value: always "false".
                    threshold: nd.split_value.unwrap_or(f64::NEG_INFINITY),
                    true_child: tc,
                    false_child: fc,
                });
            }
            trees.push(nodes);
        }
        let rf = Self {
            config: config.clone(),
            dim,
            n_classes,
            trees,
            reject_threshold: 0.0,
        };
        rf.validate()?;
        progress(1, 1);
        Ok(rf)
    }

    /// Leaf class of one tree (trees validated, so this terminates and never indexes out).
    fn tree_class(nodes: &[RfNode], x: &[f32]) -> Option<u32> {
        let mut i = 0usize;
        loop {
            let nd = nodes.get(i)?;
            if nd.true_child == 0 {
                return Some(nd.class);
            }
            let v = f64::from(*x.get(nd.feature as usize)?);
            i = if v <= nd.threshold {
                nd.true_child
            } else {
                nd.false_child
            } as usize;
        }
    }

    /// Vote fractions per class for a sample of length `dim`.
    pub fn scores(&self, x: &[f32]) -> Vec<f32> {
        let mut votes = vec![0u32; self.n_classes];
        for t in &self.trees {
            if let Some(v) = Self::tree_class(t, x).and_then(|c| votes.get_mut(c as usize)) {
                *v += 1;
            }
        }
        let n = self.trees.len().max(1) as f32;
        votes.iter().map(|&v| v as f32 / n).collect()
    }

    /// Internal consistency (for models loaded from files).
    pub fn validate(&self) -> Result<(), ClassifyError> {
        let bad = |m: String| Err(ClassifyError::InvalidModel(format!("rf: {m}")));
        if self.trees.is_empty() {
            return bad("no trees".into());
        }
        for (ti, t) in self.trees.iter().enumerate() {
            if t.is_empty() {
                return bad(format!("tree {ti} is empty"));
            }
            for (ni, nd) in t.iter().enumerate() {
                if nd.class as usize >= self.n_classes {
                    return bad(format!(
                        "tree {ti} node {ni}: class {} out of range",
                        nd.class
                    ));
                }
                if nd.true_child != 0 {
                    // Children strictly after the parent: traversal cannot loop.
                    let ok = |c: u32| (c as usize) > ni && (c as usize) < t.len();
                    if !ok(nd.true_child) || !ok(nd.false_child) {
                        return bad(format!("tree {ti} node {ni}: bad child index"));
                    }
                    if nd.feature as usize >= self.dim || nd.threshold.is_nan() {
                        return bad(format!("tree {ti} node {ni}: bad split"));
                    }
                }
            }
        }
        Ok(())
    }
}
