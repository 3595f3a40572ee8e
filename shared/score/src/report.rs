//! The typed parts of `eval`'s `report.json` and their text summaries.
//!
//! [`SceneEval`] is the scene part (`found`, `named`, `detection`, `scene_objects`,
//! `scene_per_class`, `scene_named_as`) and [`Classification`] the classification part
//! (`accuracy`, `per_class`, `confusion`, ...). Each serialises to exactly the keys the
//! report has always had, so a user's script and the checks after landing read the same
//! names; `Display` gives the lines `eval` prints.

use crate::{Calibration, PrPoint, ReliabilityBin, SceneReport};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt;

/// The scene part of `report.json`: a scene dataset's detections against its labelled
/// boxes, from a [`SceneReport`].
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SceneEval {
    /// Labelled objects of known classes found (some detection's box at IoU >= 0.5), over
    /// those labelled.
    pub found: f64,
    /// Found objects named with their class, over those found.
    pub named: f64,
    pub detection: DetectionFigures,
    pub scene_objects: SceneObjects,
    pub scene_per_class: BTreeMap<String, SceneClass>,
    /// Per labelled class with found objects: what they were called (`unknown` when not
    /// named).
    pub scene_named_as: BTreeMap<String, BTreeMap<String, u64>>,
}

/// The published detections' figures.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DetectionFigures {
    /// The score a detection needs to be published (named).
    pub score_min: f64,
    pub precision: f64,
    pub recall: f64,
    pub f1: f64,
    #[serde(rename = "true")]
    pub true_detections: u64,
    #[serde(rename = "false")]
    pub false_detections: u64,
    pub false_per_frame: f64,
    /// Mean of the known classes' average precisions.
    pub map: f64,
    /// Average precision of all detections ranked together by their best class's score.
    pub average_precision: f64,
    pub ece: f64,
    pub reliability: Vec<ReliabilityBin>,
    pub pr_curve: Vec<PrPoint>,
}

/// The counts behind the shares.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SceneObjects {
    pub frames: u64,
    pub known: u64,
    pub found: u64,
    pub named: u64,
    pub unseen_class_objects: u64,
    pub unseen_found: u64,
    pub unseen_called_unknown: u64,
    /// Named detections matching no labelled box.
    pub unmatched_detections: u64,
    pub unmatched_unknown: u64,
    pub found_called_unknown: u64,
    /// Wall time of the scene pass (reading, the graph and scoring).
    pub seconds: f64,
}

/// Per labelled or detected class.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SceneClass {
    pub labelled: u64,
    pub found: u64,
    pub named: u64,
    pub true_detections: u64,
    pub false_detections: u64,
    pub average_precision: Option<f64>,
}

impl SceneEval {
    /// `score_min`: the publishing threshold the detections were made with; `seconds`: the
    /// scene pass's wall time.
    pub fn new(r: &SceneReport, score_min: f64, seconds: f64) -> SceneEval {
        SceneEval {
            found: r.found_share,
            named: r.named_share,
            detection: DetectionFigures {
                score_min,
                precision: r.precision,
                recall: r.recall,
                f1: r.f1,
                true_detections: r.true_detections,
                false_detections: r.false_detections,
                false_per_frame: r.false_per_frame,
                map: r.map,
                average_precision: r.ranking.average_precision,
                ece: r.calibration.ece,
                reliability: r.calibration.reliability.clone(),
                pr_curve: r.ranking.curve.clone(),
            },
            scene_objects: SceneObjects {
                frames: r.frames,
                known: r.known,
                found: r.found,
                named: r.named,
                unseen_class_objects: r.unseen,
                unseen_found: r.unseen_found,
                unseen_called_unknown: r.unseen_called_unknown,
                unmatched_detections: r.unmatched_named,
                unmatched_unknown: r.unmatched_unknown,
                found_called_unknown: r.found_called_unknown,
                seconds,
            },
            scene_per_class: r
                .per_class
                .iter()
                .map(|(c, k)| {
                    (
                        c.clone(),
                        SceneClass {
                            labelled: k.labelled,
                            found: k.found,
                            named: k.named,
                            true_detections: k.true_detections,
                            false_detections: k.false_detections,
                            average_precision: k.average_precision,
                        },
                    )
                })
                .collect(),
            scene_named_as: r
                .per_class
                .iter()
                .filter(|(_, k)| !k.named_as.is_empty())
                .map(|(c, k)| (c.clone(), k.named_as.clone()))
                .collect(),
        }
    }
}

/// The summary `eval` prints: the shares, the detection figures, then a line per class.
impl fmt::Display for SceneEval {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (o, d) = (&self.scene_objects, &self.detection);
        writeln!(
            f,
            "scenes: {} frames, {} labelled objects of known classes: found {:.3}, named {:.3}; {} of unseen classes: found {}, called unknown {}",
            o.frames,
            o.known,
            self.found,
            self.named,
            o.unseen_class_objects,
            o.unseen_found,
            o.unseen_called_unknown
        )?;
        writeln!(
            f,
            "  detections (score >= {:.2}): precision {:.3}, recall {:.3}, F1 {:.3}, {} false ({:.2} per frame); mAP {:.3}; score calibration error {:.3}",
            d.score_min,
            d.precision,
            d.recall,
            d.f1,
            d.false_detections,
            d.false_per_frame,
            d.map,
            d.ece
        )?;
        write!(
            f,
            "  {} named detections match no labelled box, {} more are called unknown; {} of the found objects of known classes are called unknown",
            o.unmatched_detections, o.unmatched_unknown, o.found_called_unknown
        )?;
        for (c, row) in &self.scene_per_class {
            let wrong: Vec<String> = self
                .scene_named_as
                .get(c)
                .into_iter()
                .flatten()
                .filter(|(a, _)| *a != c)
                .map(|(a, v)| format!("{a} {v}"))
                .collect();
            let wrong = if wrong.is_empty() {
                String::new()
            } else {
                format!("; found but called: {}", wrong.join(", "))
            };
            let ap = row
                .average_precision
                .map(|a| format!(", AP {a:.3}"))
                .unwrap_or_default();
            write!(
                f,
                "\n  {c:<12} {:>4} labelled, found {:>4}, named {:>4}; detections {} right, {} wrong{ap}{wrong}",
                row.labelled, row.found, row.named, row.true_detections, row.false_detections
            )?;
        }
        Ok(())
    }
}

/// The classification part of `report.json`: labelled objects' true classes against what
/// was published for them.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Classification {
    /// Share published with their true class (called unknown counts as wrong).
    pub accuracy: f64,
    /// Share whose best class is their true class, whatever the threshold.
    pub best_class_accuracy: f64,
    pub called_unknown: u64,
    /// Expected calibration error of the best class's score.
    pub ece: f64,
    pub calibration: Calibration,
    pub samples: u64,
    pub classes: Vec<String>,
    /// `confusion[true][published]`, the last column unknown.
    pub confusion: Vec<Vec<u64>>,
    pub per_class: BTreeMap<String, ClassAccuracy>,
}

/// Per true class: the share published right (its recall) and its number of objects.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ClassAccuracy {
    pub accuracy: f64,
    pub samples: u64,
}

impl Classification {
    /// `truth`: each object's class (index into `names`); `published`: the class it was
    /// published as (-1 unknown); `best`: its best class and that class's score (a score is
    /// the probability that the best class is right, which the calibration checks).
    pub fn of(
        names: &[String],
        truth: &[usize],
        published: &[i32],
        best: &[(u32, f32)],
    ) -> Classification {
        let confusion = confusion_matrix(truth, published, names.len());
        let n = truth.len().min(published.len());
        let right = truth
            .iter()
            .zip(published)
            .filter(|&(&t, &p)| p >= 0 && p as usize == t)
            .count();
        let calibration = Calibration::of(
            truth
                .iter()
                .zip(best)
                .map(|(&t, &(b, s))| (s as f64, b as usize == t)),
            10,
        );
        let best_right = truth
            .iter()
            .zip(best)
            .filter(|(t, (b, _))| **t == *b as usize)
            .count();
        let per_class = names
            .iter()
            .zip(&confusion)
            .enumerate()
            .map(|(i, (c, row))| {
                let total: u64 = row.iter().sum();
                let accuracy = if total > 0 {
                    row[i] as f64 / total as f64
                } else {
                    0.0
                };
                (
                    c.clone(),
                    ClassAccuracy {
                        accuracy,
                        samples: total,
                    },
                )
            })
            .collect();
        Classification {
            accuracy: if n > 0 { right as f64 / n as f64 } else { 0.0 },
            best_class_accuracy: best_right as f64 / truth.len().max(1) as f64,
            called_unknown: published.iter().filter(|&&p| p < 0).count() as u64,
            ece: calibration.ece,
            calibration,
            samples: truth.len() as u64,
            classes: names.to_vec(),
            confusion,
            per_class,
        }
    }

    /// The confusion matrix in the form of the paper's Table 1 (rows: true class; columns:
    /// published, %; last column: unknown).
    pub fn confusion_table(&self) -> String {
        let classes = &self.classes;
        let w = classes.iter().map(|c| c.len()).max().unwrap_or(5).max(7);
        let mut s = format!("{:>w$}", "");
        for c in classes {
            s.push_str(&format!(" {:>w$}", c));
        }
        s.push_str(&format!(" {:>w$}\n", "unknown"));
        for (i, row) in self.confusion.iter().enumerate() {
            let total: u64 = row.iter().sum();
            s.push_str(&format!(
                "{:>w$}",
                classes.get(i).map(String::as_str).unwrap_or("?")
            ));
            for v in row {
                let pct = if total > 0 {
                    100.0 * *v as f64 / total as f64
                } else {
                    0.0
                };
                s.push_str(&format!(" {:>w$.1}", pct));
            }
            s.push('\n');
        }
        s
    }
}

/// The summary `eval` prints: the confusion table, then the accuracy line.
impl fmt::Display for Classification {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "{}", self.confusion_table())?;
        write!(
            f,
            "mean accuracy: {:.2} % over {} objects ({} called unknown; best class right {:.2} %); score calibration error {:.4}",
            100.0 * self.accuracy,
            self.samples,
            self.called_unknown,
            100.0 * self.best_class_accuracy,
            self.ece
        )
    }
}

/// Confusion matrix `m[truth][published]` with `n` rows and `n + 1` columns: the last column
/// counts unknown (`published < 0`) and out-of-range classes. Objects whose truth is `>= n`
/// are left out.
pub fn confusion_matrix(truth: &[usize], published: &[i32], n: usize) -> Vec<Vec<u64>> {
    let mut m = vec![vec![0u64; n + 1]; n];
    for (&t, &p) in truth.iter().zip(published) {
        if let Some(row) = m.get_mut(t) {
            let col = usize::try_from(p).ok().filter(|&p| p < n).unwrap_or(n);
            row[col] += 1;
        }
    }
    m
}
