//! Evaluation helpers: confusion matrix, accuracy, k-fold and leave-group-out splits.

use std::collections::BTreeMap;

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

/// Confusion matrix `m[truth][pred]` with `n` rows and `n + 1` columns: the last column
/// counts rejected ("unknown", `pred < 0`) and out-of-range predictions. Samples whose
/// truth is `>= n` are ignored.
pub fn confusion_matrix(truth: &[usize], pred: &[i32], n: usize) -> Vec<Vec<u64>> {
    let mut m = vec![vec![0u64; n + 1]; n];
    for (&t, &p) in truth.iter().zip(pred) {
        if let Some(row) = m.get_mut(t) {
            let col = if p >= 0 && (p as usize) < n {
                p as usize
            } else {
                n
            };
            row[col] += 1;
        }
    }
    m
}

/// Fraction of samples with `pred == truth` (rejections count as errors); 0 when empty.
pub fn accuracy(truth: &[usize], pred: &[i32]) -> f64 {
    let n = truth.len().min(pred.len());
    if n == 0 {
        return 0.0;
    }
    let ok = truth
        .iter()
        .zip(pred)
        .filter(|&(&t, &p)| p >= 0 && p as usize == t)
        .count();
    ok as f64 / n as f64
}

/// Shuffled k-fold split of `0..n`: `k` pairs `(train, test)`, test folds disjoint, sizes
/// differing by at most one, indices sorted. `k` is clamped to `2..=n` (nothing for `n < 2`).
pub fn kfold(n: usize, k: usize, seed: u64) -> Vec<(Vec<usize>, Vec<usize>)> {
    if n < 2 {
        return Vec::new();
    }
    let k = k.clamp(2, n);
    let mut idx: Vec<usize> = (0..n).collect();
    idx.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
    let mut fold_of = vec![0usize; n];
    for (pos, &i) in idx.iter().enumerate() {
        // Contiguous chunks of the shuffled order: fold sizes differ by at most one.
        fold_of[i] = pos * k / n;
    }
    (0..k)
        .map(|f| {
            let (test, train): (Vec<usize>, Vec<usize>) = (0..n).partition(|&i| fold_of[i] == f);
            (train, test)
        })
        .collect()
}

/// Leave-one-group-out: for each distinct group (sorted by name) `(group, train, test)`,
/// where test holds the samples of that group and train all others.
pub fn leave_group_out(groups: &[String]) -> Vec<(String, Vec<usize>, Vec<usize>)> {
    let mut by: BTreeMap<&str, Vec<usize>> = BTreeMap::new();
    for (i, g) in groups.iter().enumerate() {
        by.entry(g.as_str()).or_default().push(i);
    }
    by.into_iter()
        .map(|(g, test)| {
            let train = (0..groups.len())
                .filter(|&i| groups[i].as_str() != g)
                .collect();
            (g.to_string(), train, test)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kfold_partitions() {
        let folds = kfold(23, 5, 7);
        assert_eq!(folds.len(), 5);
        let mut seen = [0; 23];
        for (train, test) in &folds {
            assert_eq!(train.len() + test.len(), 23);
            assert!(test.len() == 4 || test.len() == 5);
            for &i in test {
                seen[i] += 1;
                assert!(!train.contains(&i));
            }
        }
        assert!(seen.iter().all(|&c| c == 1));
        assert_eq!(folds, kfold(23, 5, 7));
        assert_ne!(folds, kfold(23, 5, 8));
        assert!(kfold(1, 5, 0).is_empty());
        assert_eq!(kfold(3, 10, 0).len(), 3);
    }

    #[test]
    fn groups_and_metrics() {
        let g: Vec<String> = ["b", "a", "b", "c"].iter().map(|s| s.to_string()).collect();
        let s = leave_group_out(&g);
        assert_eq!(
            s,
            vec![
                ("a".to_string(), vec![0, 2, 3], vec![1]),
                ("b".to_string(), vec![1, 3], vec![0, 2]),
                ("c".to_string(), vec![0, 1, 2], vec![3]),
            ]
        );
        let truth = [0, 1, 1, 2];
        let pred = [0, 1, -1, 0];
        assert_eq!(accuracy(&truth, &pred), 0.5);
        assert_eq!(
            confusion_matrix(&truth, &pred, 3),
            vec![vec![1, 0, 0, 0], vec![0, 1, 0, 1], vec![1, 0, 0, 0]]
        );
    }
}
