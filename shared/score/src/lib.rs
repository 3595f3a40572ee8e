//! Scoring of depthflow's outputs against ground truth, as a library with typed reports so
//! that `eval`, the tests and any user's script score the same way.
//!
//! * [`SceneScoring`]: a scene's detections against its labelled boxes, frame by frame: the
//!   found / named figures (does the segment stage cut each labelled object out, and what is
//!   it called), and the detection metrics (precision, recall, F1 and false named detections
//!   per frame of the published detections; per-class average precision over the scores;
//!   calibration of the scores).
//! * [`Calibration`]: expected calibration error and reliability bins of scored predictions.
//! * [`SceneEval`] and [`Classification`]: the typed parts of `eval`'s `report.json`, with
//!   the summaries `eval` prints.
//! * [`svg`]: the precision-recall, reliability and confusion plots.

pub mod report;
pub mod svg;

pub use report::{
    ClassAccuracy, Classification, DetectionFigures, SceneClass, SceneEval, SceneObjects,
};

use depthflow_contract::{Detection, PixelBox};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};

/// A box counts as the same object at this intersection over union or more (PASCAL VOC).
pub const IOU_MIN: f64 = 0.5;

/// A labelled object of a frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Truth {
    pub class: String,
    pub bbox: PixelBox,
}

/// A detection as the graph published it.
#[derive(Debug, Clone, PartialEq)]
pub struct Scored {
    /// The class it was published as; `None`: called unknown.
    pub named: Option<String>,
    /// The classifier's best class (also when not named); `None` when there is none.
    pub best: Option<String>,
    /// Probability that it is an object of class `best`.
    pub score: f64,
    pub bbox: PixelBox,
}

impl Scored {
    /// A detection as the classify stage publishes it; `class_names`: the model's classes,
    /// which its class ids index (ids outside them, such as -1, are no class).
    pub fn of_detection<S: AsRef<str>>(d: &Detection, class_names: &[S]) -> Scored {
        let name = |c: i32| {
            usize::try_from(c)
                .ok()
                .and_then(|c| class_names.get(c))
                .map(|n| n.as_ref().to_string())
        };
        Scored {
            named: name(d.class_id),
            best: name(d.best_class),
            score: d.score as f64,
            bbox: d.bbox,
        }
    }
}

/// Predictions with a score each and whether they were right.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// Number of equal-width score bins.
    pub bins: usize,
    pub samples: u64,
    /// Expected calibration error: the bins' mean |accuracy - mean score|, weighted by
    /// their share of the samples.
    pub ece: f64,
    /// Largest such gap over the bins with samples.
    pub mce: f64,
    /// Per bin: samples, mean score, share right.
    pub reliability: Vec<ReliabilityBin>,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ReliabilityBin {
    pub lo: f64,
    pub hi: f64,
    pub count: u64,
    pub mean_score: f64,
    pub accuracy: f64,
}

impl Calibration {
    /// Bins `(score, right)` pairs into `bins` equal-width bins of [0, 1] (a score of 1
    /// goes in the last).
    pub fn of(pairs: impl IntoIterator<Item = (f64, bool)>, bins: usize) -> Calibration {
        let bins = bins.max(1);
        let mut sum = vec![(0u64, 0.0f64, 0u64); bins];
        for (s, right) in pairs {
            let s = if s.is_finite() {
                s.clamp(0.0, 1.0)
            } else {
                0.0
            };
            let b = ((s * bins as f64) as usize).min(bins - 1);
            sum[b].0 += 1;
            sum[b].1 += s;
            sum[b].2 += right as u64;
        }
        let samples: u64 = sum.iter().map(|b| b.0).sum();
        let (mut ece, mut mce) = (0.0, 0.0f64);
        let reliability = sum
            .iter()
            .enumerate()
            .map(|(b, &(n, s, r))| {
                let (mean_score, accuracy) = if n > 0 {
                    (s / n as f64, r as f64 / n as f64)
                } else {
                    (0.0, 0.0)
                };
                if n > 0 {
                    let gap = (accuracy - mean_score).abs();
                    ece += gap * n as f64 / samples as f64;
                    mce = mce.max(gap);
                }
                ReliabilityBin {
                    lo: b as f64 / bins as f64,
                    hi: (b + 1) as f64 / bins as f64,
                    count: n,
                    mean_score,
                    accuracy,
                }
            })
            .collect();
        Calibration {
            bins,
            samples,
            ece,
            mce,
            reliability,
        }
    }
}

/// One point of a precision-recall curve: at scores of `threshold` and above.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PrPoint {
    pub threshold: f64,
    pub precision: f64,
    pub recall: f64,
}

/// Detections of one class (or all classes) ranked by score against `positives` labelled
/// objects: the precision-recall curve (one point per distinct score) and the average
/// precision (the area under its precision envelope, PASCAL VOC 2010 onwards).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Ranking {
    pub positives: u64,
    pub detections: u64,
    pub average_precision: f64,
    pub curve: Vec<PrPoint>,
}

impl Ranking {
    /// `hits`: each ranked detection's score and whether it matched a labelled object.
    pub fn of(mut hits: Vec<(f64, bool)>, positives: u64) -> Ranking {
        hits.sort_by(|a, b| b.0.total_cmp(&a.0));
        let mut curve: Vec<PrPoint> = Vec::new();
        let (mut tp, mut n) = (0u64, 0u64);
        for (i, &(s, hit)) in hits.iter().enumerate() {
            tp += hit as u64;
            n += 1;
            // One point per distinct score: a threshold cannot split equal scores.
            if hits.get(i + 1).is_none_or(|next| next.0 < s) {
                curve.push(PrPoint {
                    threshold: s,
                    precision: tp as f64 / n as f64,
                    recall: if positives > 0 {
                        tp as f64 / positives as f64
                    } else {
                        0.0
                    },
                });
            }
        }
        // Area under the envelope max_{r' >= r} p(r').
        let mut ap = 0.0;
        let mut best = 0.0f64;
        let mut prev_recall = curve.last().map_or(0.0, |p| p.recall);
        for p in curve.iter().rev() {
            ap += (prev_recall - p.recall) * best;
            best = best.max(p.precision);
            prev_recall = p.recall;
        }
        ap += prev_recall * best;
        Ranking {
            positives,
            detections: hits.len() as u64,
            average_precision: if positives > 0 { ap } else { 0.0 },
            curve,
        }
    }
}

/// Per labelled class of a scene dataset.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ClassScore {
    pub labelled: u64,
    /// Labelled objects some detection's box matches (any name).
    pub found: u64,
    /// Found objects whose detection carries their class.
    pub named: u64,
    /// Published detections of this class matching an object of it / all of this class.
    pub true_detections: u64,
    pub false_detections: u64,
    /// Average precision of this class's detections over their scores (known classes).
    pub average_precision: Option<f64>,
    /// What its found objects were called (`unknown` when not named).
    pub named_as: BTreeMap<String, u64>,
}

/// What a scene dataset's detections scored.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SceneReport {
    pub frames: u64,
    /// Labelled objects of classes the model knows.
    pub known: u64,
    pub found: u64,
    pub named: u64,
    /// `found / known`.
    pub found_share: f64,
    /// `named / found`.
    pub named_share: f64,
    /// Labelled objects of classes the model does not know; found; found and called unknown.
    pub unseen: u64,
    pub unseen_found: u64,
    pub unseen_called_unknown: u64,
    /// Published (named) detections: right (a labelled object of that class at IoU >= 0.5,
    /// each object once) and wrong.
    pub true_detections: u64,
    pub false_detections: u64,
    /// `true / (true + false)` of the published detections.
    pub precision: f64,
    /// Known labelled objects a published detection names right, over `known`.
    pub recall: f64,
    pub f1: f64,
    pub false_per_frame: f64,
    /// Named detections matching no labelled box at all (any class).
    pub unmatched_named: u64,
    /// Detections called unknown matching no labelled box.
    pub unmatched_unknown: u64,
    /// Found objects of known classes called unknown.
    pub found_called_unknown: u64,
    /// Mean of the known classes' average precisions (classes with labelled objects).
    pub map: f64,
    /// Every detection's best class and score, ranked: the precision-recall curve of the
    /// threshold on the score (all classes together).
    pub ranking: Ranking,
    /// Calibration of the scores: a detection is right when it matches a labelled object of
    /// its best class (the matching of the ranking).
    pub calibration: Calibration,
    pub per_class: BTreeMap<String, ClassScore>,
    /// Per class, the ranking of its detections (the curves of the plot).
    pub class_rankings: BTreeMap<String, Ranking>,
}

impl SceneReport {
    /// The precision-recall plot: all detections, and each class with labelled objects;
    /// `score_min` marks the publishing threshold.
    pub fn pr_svg(&self, score_min: f64) -> String {
        let classes: Vec<(&str, &Ranking)> = self
            .class_rankings
            .iter()
            .filter(|(_, k)| k.positives > 0)
            .map(|(c, k)| (c.as_str(), k))
            .collect();
        svg::precision_recall(&self.ranking, &classes, Some(score_min))
    }

    /// The reliability diagram of the detections' scores.
    pub fn reliability_svg(&self) -> String {
        svg::reliability(&self.calibration, "the scene detections")
    }
}

/// Accumulates frames of a scene dataset, then [`SceneScoring::report`].
#[derive(Debug, Clone, Default)]
pub struct SceneScoring {
    /// The model's classes, in its order (detections' class ids index them).
    names: Vec<String>,
    known: BTreeSet<String>,
    frames: u64,
    per_class: BTreeMap<String, ClassScore>,
    /// Per known class: (score, hit) of every detection whose best class it is.
    hits: BTreeMap<String, Vec<(f64, bool)>>,
    counts: Counts,
}

#[derive(Debug, Clone, Default)]
struct Counts {
    known: u64,
    found: u64,
    named: u64,
    unseen: u64,
    unseen_found: u64,
    unseen_called_unknown: u64,
    true_detections: u64,
    false_detections: u64,
    unmatched_named: u64,
    unmatched_unknown: u64,
    found_called_unknown: u64,
}

/// How a frame's detections matched its labelled objects (indices into the frame's lists).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FrameMatch {
    /// Per labelled object: the detection found on it (best box IoU >= 0.5, each detection
    /// once, objects in the given order).
    pub found: Vec<Option<usize>>,
    /// Per detection: whether it was published and right.
    pub right: Vec<bool>,
}

impl SceneScoring {
    /// `known`: the classes the model names, in its order.
    pub fn new<S: AsRef<str>>(known: &[S]) -> SceneScoring {
        let names: Vec<String> = known.iter().map(|s| s.as_ref().to_string()).collect();
        SceneScoring {
            known: names.iter().cloned().collect(),
            names,
            ..Default::default()
        }
    }

    /// Scores one frame's detections as the classify stage published them (their class ids
    /// index the classes given to [`SceneScoring::new`]; see [`Scored::of_detection`]).
    pub fn add_detections(&mut self, truth: &[Truth], dets: &[Detection]) -> FrameMatch {
        let scored: Vec<Scored> = dets
            .iter()
            .map(|d| Scored::of_detection(d, &self.names))
            .collect();
        self.add_frame(truth, &scored)
    }

    /// Scores one frame with labelled objects.
    pub fn add_frame(&mut self, truth: &[Truth], dets: &[Scored]) -> FrameMatch {
        self.frames += 1;
        let c = &mut self.counts;
        // Found / named: each labelled object takes the unused detection of the best box IoU.
        let mut used = vec![false; dets.len()];
        let mut found = Vec::with_capacity(truth.len());
        for t in truth {
            let best = dets
                .iter()
                .enumerate()
                .filter(|(i, _)| !used[*i])
                .map(|(i, d)| (d.bbox.iou(&t.bbox), i))
                .max_by(|a, b| a.0.total_cmp(&b.0));
            let hit = best.filter(|b| b.0 >= IOU_MIN).map(|b| b.1);
            if let Some(i) = hit {
                used[i] = true;
            }
            found.push(hit);
            let row = self.per_class.entry(t.class.clone()).or_default();
            row.labelled += 1;
            let called = hit.map(|i| dets[i].named.clone().unwrap_or_else(|| "unknown".into()));
            if let Some(called) = &called {
                row.found += 1;
                *row.named_as.entry(called.clone()).or_default() += 1;
            }
            if self.known.contains(&t.class) {
                c.known += 1;
                if let Some(i) = hit {
                    c.found += 1;
                    if dets[i].named.as_deref() == Some(t.class.as_str()) {
                        c.named += 1;
                        row.named += 1;
                    }
                    c.found_called_unknown += dets[i].named.is_none() as u64;
                }
            } else {
                c.unseen += 1;
                if let Some(i) = hit {
                    c.unseen_found += 1;
                    c.unseen_called_unknown += dets[i].named.is_none() as u64;
                }
            }
        }
        for (d, u) in dets.iter().zip(&used) {
            if !*u {
                if d.named.is_some() {
                    c.unmatched_named += 1;
                } else {
                    c.unmatched_unknown += 1;
                }
            }
        }
        // Published detections: highest score first, each takes the unmatched labelled
        // object of its class with the best IoU (>= 0.5).
        let right = match_by_class(truth, dets, |d| d.named.as_deref());
        for (d, &r) in dets.iter().zip(&right) {
            if let Some(n) = &d.named {
                let row = self.per_class.entry(n.clone()).or_default();
                if r {
                    c.true_detections += 1;
                    row.true_detections += 1;
                } else {
                    c.false_detections += 1;
                    row.false_detections += 1;
                }
            }
        }
        // Every detection by its best class, whatever the threshold: the ranking.
        let hit = match_by_class(truth, dets, |d| d.best.as_deref());
        for (d, &h) in dets.iter().zip(&hit) {
            if let Some(b) = d.best.as_ref().filter(|b| self.known.contains(*b)) {
                self.hits.entry(b.clone()).or_default().push((d.score, h));
            }
        }
        FrameMatch { found, right }
    }

    pub fn report(&self) -> SceneReport {
        let c = &self.counts;
        let frac = |a: u64, b: u64| if b > 0 { a as f64 / b as f64 } else { 0.0 };
        let precision = frac(c.true_detections, c.true_detections + c.false_detections);
        let recall = frac(c.true_detections, c.known);
        let f1 = if precision + recall > 0.0 {
            2.0 * precision * recall / (precision + recall)
        } else {
            0.0
        };
        let mut per_class = self.per_class.clone();
        let mut class_rankings = BTreeMap::new();
        let mut aps = Vec::new();
        for k in &self.known {
            let positives = per_class.get(k).map_or(0, |r| r.labelled);
            let r = Ranking::of(self.hits.get(k).cloned().unwrap_or_default(), positives);
            if positives > 0 {
                aps.push(r.average_precision);
                per_class.entry(k.clone()).or_default().average_precision =
                    Some(r.average_precision);
            }
            if positives > 0 || r.detections > 0 {
                class_rankings.insert(k.clone(), r);
            }
        }
        let all: Vec<(f64, bool)> = self.hits.values().flatten().copied().collect();
        SceneReport {
            frames: self.frames,
            known: c.known,
            found: c.found,
            named: c.named,
            found_share: frac(c.found, c.known),
            named_share: frac(c.named, c.found),
            unseen: c.unseen,
            unseen_found: c.unseen_found,
            unseen_called_unknown: c.unseen_called_unknown,
            true_detections: c.true_detections,
            false_detections: c.false_detections,
            precision,
            recall,
            f1,
            false_per_frame: frac(c.false_detections, self.frames),
            unmatched_named: c.unmatched_named,
            unmatched_unknown: c.unmatched_unknown,
            found_called_unknown: c.found_called_unknown,
            map: if aps.is_empty() {
                0.0
            } else {
                aps.iter().sum::<f64>() / aps.len() as f64
            },
            calibration: Calibration::of(all.iter().copied(), 10),
            ranking: Ranking::of(all, c.known),
            per_class,
            class_rankings,
        }
    }
}

/// Greedy matching of detections with a class (`class_of`) to labelled objects of that
/// class, highest score first (ties: the earlier detection), each object once, at box IoU
/// `IOU_MIN` or more: whether each detection matched.
fn match_by_class<'a>(
    truth: &[Truth],
    dets: &'a [Scored],
    class_of: impl Fn(&'a Scored) -> Option<&'a str>,
) -> Vec<bool> {
    let mut order: Vec<usize> = (0..dets.len()).collect();
    order.sort_by(|&a, &b| dets[b].score.total_cmp(&dets[a].score).then(a.cmp(&b)));
    let mut taken = vec![false; truth.len()];
    let mut hit = vec![false; dets.len()];
    for i in order {
        let Some(class) = class_of(&dets[i]) else {
            continue;
        };
        let best = truth
            .iter()
            .enumerate()
            .filter(|(j, t)| !taken[*j] && t.class == class)
            .map(|(j, t)| (dets[i].bbox.iou(&t.bbox), j))
            .max_by(|a, b| a.0.total_cmp(&b.0));
        if let Some((_, j)) = best.filter(|b| b.0 >= IOU_MIN) {
            taken[j] = true;
            hit[i] = true;
        }
    }
    hit
}

#[cfg(test)]
mod tests {
    use super::*;

    fn b(x0: u32, y0: u32, x1: u32, y1: u32) -> PixelBox {
        PixelBox { x0, y0, x1, y1 }
    }
    fn t(c: &str, bbox: PixelBox) -> Truth {
        Truth {
            class: c.into(),
            bbox,
        }
    }
    fn d(named: Option<&str>, best: &str, score: f64, bbox: PixelBox) -> Scored {
        Scored {
            named: named.map(String::from),
            best: Some(best.into()),
            score,
            bbox,
        }
    }

    #[test]
    fn precision_recall_and_false_detections_per_frame() {
        let mut s = SceneScoring::new(&["mug", "can"]);
        let mug = b(0, 0, 10, 10);
        let can = b(20, 0, 30, 10);
        // Frame 1: the mug named right, the can called mug (wrong), a clutter detection
        // named can (wrong), one unknown.
        s.add_frame(
            &[t("mug", mug), t("can", can)],
            &[
                d(Some("mug"), "mug", 0.9, b(0, 0, 10, 9)),
                d(Some("mug"), "mug", 0.6, b(20, 0, 30, 10)),
                d(Some("can"), "can", 0.7, b(50, 50, 60, 60)),
                d(None, "can", 0.2, b(70, 70, 80, 80)),
            ],
        );
        // Frame 2: the can named right; the mug missed.
        s.add_frame(
            &[t("mug", mug), t("can", can)],
            &[d(Some("can"), "can", 0.8, b(21, 0, 30, 10))],
        );
        let r = s.report();
        assert_eq!((r.frames, r.known, r.found, r.named), (2, 4, 3, 2));
        assert_eq!((r.true_detections, r.false_detections), (2, 2));
        assert!((r.precision - 0.5).abs() < 1e-12);
        assert!((r.recall - 0.5).abs() < 1e-12);
        assert!((r.f1 - 0.5).abs() < 1e-12);
        assert!((r.false_per_frame - 1.0).abs() < 1e-12);
        assert_eq!((r.unmatched_named, r.unmatched_unknown), (1, 1));
        assert_eq!(r.per_class["can"].named_as["mug"], 1);
        assert_eq!(
            (
                r.per_class["mug"].true_detections,
                r.per_class["mug"].false_detections
            ),
            (1, 1)
        );
        // mug: ranked 0.9 hit, 0.6 miss; 2 mugs labelled -> AP 0.5.
        assert!((r.per_class["mug"].average_precision.unwrap() - 0.5).abs() < 1e-12);
        // can: 0.8 hit, 0.7 miss, 0.2 miss; 2 cans -> AP 0.5.
        assert!((r.per_class["can"].average_precision.unwrap() - 0.5).abs() < 1e-12);
        assert!((r.map - 0.5).abs() < 1e-12);
        assert_eq!(r.ranking.detections, 5);
    }

    #[test]
    fn unseen_classes_are_never_true_and_an_object_is_matched_once() {
        let mut s = SceneScoring::new(&["banana"]);
        let torch = b(0, 0, 10, 10);
        s.add_frame(
            &[t("flashlight", torch)],
            &[
                d(Some("banana"), "banana", 0.9, torch),
                d(Some("banana"), "banana", 0.8, torch),
            ],
        );
        let r = s.report();
        assert_eq!(
            (r.known, r.unseen, r.unseen_found, r.unseen_called_unknown),
            (0, 1, 1, 0)
        );
        assert_eq!((r.true_detections, r.false_detections), (0, 2));
        let mut s = SceneScoring::new(&["mug"]);
        let mug = b(0, 0, 10, 10);
        s.add_frame(
            &[t("mug", mug)],
            &[
                d(Some("mug"), "mug", 0.5, mug),
                d(Some("mug"), "mug", 0.9, mug),
            ],
        );
        let r = s.report();
        assert_eq!((r.true_detections, r.false_detections), (1, 1));
    }

    #[test]
    fn average_precision_of_known_rankings() {
        // Hits at ranks 1 and 3 of 3 positives: envelope 1.0 up to recall 1/3, 2/3 up to 2/3.
        let r = Ranking::of(vec![(0.9, true), (0.8, false), (0.7, true)], 3);
        assert!((r.average_precision - (1.0 / 3.0 + 2.0 / 9.0)).abs() < 1e-12);
        assert_eq!(r.curve.len(), 3);
        // Equal scores make one point.
        let r = Ranking::of(vec![(0.5, true), (0.5, false)], 1);
        assert_eq!(r.curve.len(), 1);
        assert!((r.average_precision - 0.5).abs() < 1e-12);
        assert_eq!(Ranking::of(vec![(0.5, false)], 0).average_precision, 0.0);
        let perfect = Ranking::of(vec![(0.9, true), (0.1, true)], 2);
        assert!((perfect.average_precision - 1.0).abs() < 1e-12);
    }

    #[test]
    fn calibration_error_of_known_bins() {
        // 10 predictions at 0.95 of which 9 right, 10 at 0.55 of which 5 right.
        let mut pairs = vec![(0.95, true); 9];
        pairs.push((0.95, false));
        pairs.extend(vec![(0.55, true); 5]);
        pairs.extend(vec![(0.55, false); 5]);
        let c = Calibration::of(pairs, 10);
        assert_eq!(c.samples, 20);
        assert!((c.ece - 0.5 * 0.05 - 0.5 * 0.05).abs() < 1e-12, "{}", c.ece);
        assert!((c.mce - 0.05).abs() < 1e-12);
        assert_eq!(c.reliability[9].count, 10);
        assert!((c.reliability[5].accuracy - 0.5).abs() < 1e-12);
        // A score of exactly 1 falls in the last bin; out-of-range scores are clamped.
        let c = Calibration::of([(1.0, true), (1.5, true), (-1.0, false)], 4);
        assert_eq!(c.reliability[3].count, 2);
        assert_eq!(c.reliability[0].count, 1);
        assert_eq!(c.ece, 0.0);
    }
}
