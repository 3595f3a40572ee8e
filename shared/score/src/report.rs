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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{SceneScoring, Scored, Truth};
    use depthflow_contract::{Detection as Published, PixelBox};
    use std::collections::BTreeSet;

    fn b(x0: u32, y0: u32, x1: u32, y1: u32) -> PixelBox {
        PixelBox { x0, y0, x1, y1 }
    }

    /// A detection as the classify stage publishes it (class ids into `["mug", "can"]`).
    fn det(class_id: i32, best_class: i32, score: f32, bbox: PixelBox) -> Published {
        Published {
            class_id,
            best_class,
            score,
            bbox,
            ..Default::default()
        }
    }

    /// Two frames of a mug and a can. Frame 1: the mug named right (IoU 0.9); the can found
    /// but called unknown; a can named on clutter. Frame 2: the can named right; the mug
    /// called can.
    fn two_frames() -> SceneEval {
        let truth = [
            Truth {
                class: "mug".into(),
                bbox: b(0, 0, 10, 10),
            },
            Truth {
                class: "can".into(),
                bbox: b(20, 0, 30, 10),
            },
        ];
        let mut s = SceneScoring::new(&["mug", "can"]);
        let m = s.add_detections(
            &truth,
            &[
                det(0, 0, 0.9, b(0, 0, 10, 9)),
                det(-1, 1, 0.4, b(20, 0, 30, 10)),
                det(1, 1, 0.7, b(50, 50, 60, 60)),
            ],
        );
        assert_eq!(m.found, [Some(0), Some(1)]);
        assert_eq!(m.right, [true, false, false]);
        let m = s.add_detections(
            &truth,
            &[
                det(1, 1, 0.8, b(21, 0, 30, 10)),
                det(1, 1, 0.6, b(0, 0, 10, 10)),
            ],
        );
        assert_eq!(m.found, [Some(1), Some(0)]);
        assert_eq!(m.right, [true, false]);
        SceneEval::new(&s.report(), 0.5, 1.5)
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-9
    }

    #[test]
    fn scene_figures_of_hand_built_frames() {
        let e = two_frames();
        let o = &e.scene_objects;
        assert_eq!((o.frames, o.known, o.found, o.named), (2, 4, 4, 2));
        assert_eq!((o.unmatched_detections, o.unmatched_unknown), (1, 0));
        assert_eq!(o.found_called_unknown, 1);
        assert_eq!((e.found, e.named), (1.0, 0.5));
        let d = &e.detection;
        assert_eq!((d.true_detections, d.false_detections), (2, 2));
        assert!(close(d.precision, 0.5) && close(d.recall, 0.5) && close(d.f1, 0.5));
        assert!(close(d.false_per_frame, 1.0));
        // mug: its one ranked detection (0.9) hits, of 2 labelled -> AP 0.5. can: ranked
        // 0.8 hit, 0.7 miss, 0.6 miss, 0.4 hit of 2 -> 0.5 * 1 + 0.5 * 0.5 = 0.75.
        let ap = |c: &str| e.scene_per_class[c].average_precision.unwrap();
        assert!(close(ap("mug"), 0.5) && close(ap("can"), 0.75));
        assert!(close(d.map, 0.625));
        // All five ranked together against the 4 objects: precision 1 up to recall 0.5,
        // then 0.6 up to 0.75.
        assert!(close(d.average_precision, 0.65));
        assert_eq!(d.pr_curve.len(), 5);
        // Right at 0.9, 0.8, 0.4 (gaps 0.1, 0.2, 0.6); wrong at 0.7 and 0.6 (0.7 as f32 falls
        // just under, in 0.6's bin: gap 0.65 twice).
        assert!((d.ece - 0.44).abs() < 1e-6, "{}", d.ece);
        let can = &e.scene_per_class["can"];
        assert_eq!(
            (can.labelled, can.found, can.named),
            (2, 2, 1),
            "the can called unknown is found, not named"
        );
        assert_eq!((can.true_detections, can.false_detections), (1, 2));
        assert_eq!(
            e.scene_named_as["mug"],
            BTreeMap::from([("can".into(), 1), ("mug".into(), 1)])
        );
        assert_eq!(
            e.scene_named_as["can"],
            BTreeMap::from([("can".into(), 1), ("unknown".into(), 1)])
        );
    }

    #[test]
    fn scene_summary_lines() {
        let text = two_frames().to_string();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(
            lines,
            [
                "scenes: 2 frames, 4 labelled objects of known classes: found 1.000, named 0.500; 0 of unseen classes: found 0, called unknown 0",
                "  detections (score >= 0.50): precision 0.500, recall 0.500, F1 0.500, 2 false (1.00 per frame); mAP 0.625; score calibration error 0.440",
                "  1 named detections match no labelled box, 0 more are called unknown; 1 of the found objects of known classes are called unknown",
                "  can             2 labelled, found    2, named    1; detections 1 right, 2 wrong, AP 0.750; found but called: unknown 1",
                "  mug             2 labelled, found    2, named    1; detections 1 right, 0 wrong, AP 0.500; found but called: can 1",
            ]
        );
        assert!(!text.ends_with('\n'), "println! adds the last newline");
    }

    fn keys(v: &serde_json::Value) -> BTreeSet<&str> {
        v.as_object().unwrap().keys().map(String::as_str).collect()
    }

    fn set<'a>(k: &[&'a str]) -> BTreeSet<&'a str> {
        k.iter().copied().collect()
    }

    /// The names the checks after landing and users' scripts read.
    #[test]
    fn scene_report_keys_are_pinned() {
        let v = serde_json::to_value(two_frames()).unwrap();
        assert_eq!(
            keys(&v),
            set(&[
                "detection",
                "found",
                "named",
                "scene_named_as",
                "scene_objects",
                "scene_per_class"
            ])
        );
        assert_eq!(
            keys(&v["detection"]),
            set(&[
                "average_precision",
                "ece",
                "f1",
                "false",
                "false_per_frame",
                "map",
                "pr_curve",
                "precision",
                "recall",
                "reliability",
                "score_min",
                "true"
            ])
        );
        assert_eq!(
            (
                v["detection"]["true"].as_u64(),
                v["detection"]["false"].as_u64()
            ),
            (Some(2), Some(2))
        );
        assert_eq!(
            keys(&v["scene_objects"]),
            set(&[
                "found",
                "found_called_unknown",
                "frames",
                "known",
                "named",
                "seconds",
                "unmatched_detections",
                "unmatched_unknown",
                "unseen_called_unknown",
                "unseen_class_objects",
                "unseen_found"
            ])
        );
        assert_eq!(
            keys(&v["scene_per_class"]["mug"]),
            set(&[
                "average_precision",
                "false_detections",
                "found",
                "labelled",
                "named",
                "true_detections"
            ])
        );
        assert_eq!(
            keys(&v["detection"]["pr_curve"][0]),
            set(&["precision", "recall", "threshold"])
        );
        assert_eq!(
            keys(&v["detection"]["reliability"][0]),
            set(&["accuracy", "count", "hi", "lo", "mean_score"])
        );
        assert_eq!(v["found"].as_f64(), Some(1.0));
        assert_eq!(v["named"].as_f64(), Some(0.5));
    }

    #[test]
    fn scene_report_round_trips() {
        let e = two_frames();
        let text = serde_json::to_string_pretty(&e).unwrap();
        let back: SceneEval = serde_json::from_str(&text).unwrap();
        assert_eq!(back, e);
    }

    /// Classes a, b, c; six objects: a a a b b c published a a unknown b a c, best classes
    /// a a b b a c.
    fn six_objects() -> Classification {
        let names = ["a", "b", "c"].map(String::from);
        Classification::of(
            &names,
            &[0, 0, 0, 1, 1, 2],
            &[0, 0, -1, 1, 0, 2],
            &[(0, 0.9), (0, 0.8), (1, 0.3), (1, 0.75), (0, 0.6), (2, 0.95)],
        )
    }

    #[test]
    fn classification_figures_of_hand_built_objects() {
        let c = six_objects();
        assert_eq!(
            c.confusion,
            [vec![2, 0, 0, 1], vec![1, 1, 0, 0], vec![0, 0, 1, 0]]
        );
        assert!(close(c.accuracy, 4.0 / 6.0));
        assert!(close(c.best_class_accuracy, 4.0 / 6.0));
        assert_eq!((c.samples, c.called_unknown), (6, 1));
        let pc = |k: &str| (c.per_class[k].accuracy, c.per_class[k].samples);
        assert_eq!(pc("a").1, 3);
        assert!(close(pc("a").0, 2.0 / 3.0));
        assert_eq!(pc("b"), (0.5, 2));
        assert_eq!(pc("c"), (1.0, 1));
        // Bins: 9 (0.9, 0.95; both right), 8, 7 (0.75) right; 6, 3 wrong:
        // (2 * 0.075 + 0.2 + 0.25 + 0.6 + 0.3) / 6.
        assert!((c.ece - 0.25).abs() < 1e-6, "{}", c.ece);
        assert_eq!(c.ece, c.calibration.ece);
        assert_eq!(c.calibration.samples, 6);
        // A truth outside the classes is left out of the matrix, as a class id past them
        // counts as unknown.
        assert_eq!(
            confusion_matrix(&[0, 5, 1], &[7, 0, 1], 2),
            [vec![0, 0, 1], vec![0, 1, 0]]
        );
        let empty = Classification::of(&[], &[], &[], &[]);
        assert_eq!((empty.accuracy, empty.samples), (0.0, 0));
    }

    #[test]
    fn classification_summary_lines() {
        let text = six_objects().to_string();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(
            lines,
            [
                "              a       b       c unknown",
                "      a    66.7     0.0     0.0    33.3",
                "      b    50.0    50.0     0.0     0.0",
                "      c     0.0     0.0   100.0     0.0",
                "",
                "mean accuracy: 66.67 % over 6 objects (1 called unknown; best class right 66.67 %); score calibration error 0.2500",
            ]
        );
    }

    #[test]
    fn classification_keys_are_pinned_and_round_trip() {
        let c = six_objects();
        let v = serde_json::to_value(&c).unwrap();
        assert_eq!(
            keys(&v),
            set(&[
                "accuracy",
                "best_class_accuracy",
                "called_unknown",
                "calibration",
                "classes",
                "confusion",
                "ece",
                "per_class",
                "samples"
            ])
        );
        assert_eq!(keys(&v["per_class"]["b"]), set(&["accuracy", "samples"]));
        assert_eq!(v["per_class"]["b"]["accuracy"].as_f64(), Some(0.5));
        assert_eq!(v["confusion"][1], serde_json::json!([1, 1, 0, 0]));
        let back: Classification =
            serde_json::from_str(&serde_json::to_string(&c).unwrap()).unwrap();
        assert_eq!(back, c);
    }

    #[test]
    fn published_detections_become_score_inputs() {
        let names = ["mug", "can"];
        let s = Scored::of_detection(&det(1, 1, 0.75, b(1, 2, 3, 4)), &names);
        assert_eq!(
            s,
            Scored {
                named: Some("can".into()),
                best: Some("can".into()),
                score: 0.75,
                bbox: b(1, 2, 3, 4)
            }
        );
        // Unknown keeps its best class; an id past the model's classes is no class.
        let s = Scored::of_detection(&det(-1, 0, 0.25, b(0, 0, 1, 1)), &names);
        assert_eq!((s.named, s.best.as_deref()), (None, Some("mug")));
        let s = Scored::of_detection(&det(2, -1, 0.25, b(0, 0, 1, 1)), &names);
        assert_eq!((s.named, s.best), (None, None));
    }
}
