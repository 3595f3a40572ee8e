//! Plots as standalone SVG: precision-recall curves and reliability diagrams.

use crate::{Calibration, Ranking};
use std::fmt::Write;

const W: f64 = 520.0;
const H: f64 = 440.0;
const LEFT: f64 = 60.0;
const TOP: f64 = 30.0;
const SIDE: f64 = 340.0;

/// Distinct colours for curves, cycled.
const COLOURS: [&str; 8] = [
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#17becf",
];

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// Unit square [0, 1]^2 with axes, grid and labels; `(x, y)` maps to pixels by `at`.
fn frame(title: &str, xlabel: &str, ylabel: &str) -> String {
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{W}\" height=\"{H}\" font-family=\"sans-serif\" font-size=\"11\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n<text x=\"{}\" y=\"18\" text-anchor=\"middle\" font-size=\"13\">{}</text>\n",
        LEFT + SIDE / 2.0,
        escape(title)
    );
    for k in 0..=10 {
        let f = k as f64 / 10.0;
        let (x, y) = at(f, f);
        let _ = write!(
            s,
            "<line x1=\"{x}\" y1=\"{TOP}\" x2=\"{x}\" y2=\"{}\" stroke=\"#eee\"/>\n<line x1=\"{LEFT}\" y1=\"{y}\" x2=\"{}\" y2=\"{y}\" stroke=\"#eee\"/>\n",
            TOP + SIDE,
            LEFT + SIDE
        );
        if k % 2 == 0 {
            let _ = write!(
                s,
                "<text x=\"{x}\" y=\"{}\" text-anchor=\"middle\">{f:.1}</text>\n<text x=\"{}\" y=\"{}\" text-anchor=\"end\">{f:.1}</text>\n",
                TOP + SIDE + 14.0,
                LEFT - 6.0,
                y + 4.0
            );
        }
    }
    let _ = write!(
        s,
        "<rect x=\"{LEFT}\" y=\"{TOP}\" width=\"{SIDE}\" height=\"{SIDE}\" fill=\"none\" stroke=\"#333\"/>\n<text x=\"{}\" y=\"{}\" text-anchor=\"middle\">{}</text>\n<text x=\"16\" y=\"{}\" text-anchor=\"middle\" transform=\"rotate(-90 16 {})\">{}</text>\n",
        LEFT + SIDE / 2.0,
        TOP + SIDE + 32.0,
        escape(xlabel),
        TOP + SIDE / 2.0,
        TOP + SIDE / 2.0,
        escape(ylabel)
    );
    s
}

fn at(x: f64, y: f64) -> (f64, f64) {
    (
        LEFT + SIDE * x.clamp(0.0, 1.0),
        TOP + SIDE * (1.0 - y.clamp(0.0, 1.0)),
    )
}

/// Precision against recall: the pooled ranking in black, one coloured curve per class, and
/// the operating point at `threshold` (the published detections) as a dot.
pub fn precision_recall(
    all: &Ranking,
    classes: &[(&str, &Ranking)],
    threshold: Option<f64>,
) -> String {
    let mut s = frame("precision-recall over the score", "recall", "precision");
    let poly = |r: &Ranking, colour: &str, width: f64| {
        let mut pts = String::new();
        for p in &r.curve {
            let (x, y) = at(p.recall, p.precision);
            let _ = write!(pts, "{x:.1},{y:.1} ");
        }
        format!(
            "<polyline points=\"{pts}\" fill=\"none\" stroke=\"{colour}\" stroke-width=\"{width}\"/>\n"
        )
    };
    let mut legend_y = TOP + 10.0;
    let legend_x = LEFT + SIDE + 12.0;
    for (k, (name, r)) in classes.iter().enumerate() {
        let colour = COLOURS[k % COLOURS.len()];
        s.push_str(&poly(r, colour, 1.2));
        let _ = writeln!(
            s,
            "<rect x=\"{legend_x}\" y=\"{}\" width=\"10\" height=\"10\" fill=\"{colour}\"/><text x=\"{}\" y=\"{}\">{} AP {:.2}</text>",
            legend_y - 9.0,
            legend_x + 14.0,
            legend_y,
            escape(name),
            r.average_precision
        );
        legend_y += 16.0;
    }
    s.push_str(&poly(all, "black", 2.0));
    let _ = writeln!(
        s,
        "<rect x=\"{legend_x}\" y=\"{}\" width=\"10\" height=\"10\" fill=\"black\"/><text x=\"{}\" y=\"{}\">all, AP {:.2}</text>",
        legend_y - 9.0,
        legend_x + 14.0,
        legend_y,
        all.average_precision
    );
    if let Some(t) = threshold {
        // The lowest-score point at or above the threshold: what is published.
        if let Some(p) = all.curve.iter().rev().find(|p| p.threshold >= t) {
            let (x, y) = at(p.recall, p.precision);
            let _ = write!(
                s,
                "<circle cx=\"{x}\" cy=\"{y}\" r=\"5\" fill=\"red\"/>\n<text x=\"{}\" y=\"{}\" fill=\"red\">score &gt;= {t:.2}: P {:.2} R {:.2}</text>\n",
                x + 8.0,
                y - 8.0,
                p.precision,
                p.recall
            );
        }
    }
    s.push_str("</svg>\n");
    s
}

/// Reliability diagram: per score bin, the share right (bars) against the diagonal, with
/// each bin's count and the expected calibration error.
pub fn reliability(c: &Calibration, what: &str) -> String {
    let title = format!("reliability of {what}: ECE {:.3}", c.ece);
    let mut s = frame(&title, "score", "share right");
    let (x0, y0) = at(0.0, 0.0);
    let (x1, y1) = at(1.0, 1.0);
    let _ = writeln!(
        s,
        "<line x1=\"{x0}\" y1=\"{y0}\" x2=\"{x1}\" y2=\"{y1}\" stroke=\"#999\" stroke-dasharray=\"4 3\"/>"
    );
    for b in c.reliability.iter().filter(|b| b.count > 0) {
        let (bx0, by) = at(b.lo, b.accuracy);
        let (bx1, _) = at(b.hi, 0.0);
        let _ = writeln!(
            s,
            "<rect x=\"{bx0:.1}\" y=\"{by:.1}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"#1f77b4\" fill-opacity=\"0.7\" stroke=\"#114\"/>",
            bx1 - bx0,
            y0 - by
        );
        let (mx, my) = at(b.mean_score, b.mean_score);
        let _ = write!(
            s,
            "<circle cx=\"{mx:.1}\" cy=\"{my:.1}\" r=\"3\" fill=\"#d62728\"/>\n<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\" font-size=\"9\">{}</text>\n",
            (bx0 + bx1) / 2.0,
            by - 3.0,
            b.count
        );
    }
    let _ = writeln!(
        s,
        "<text x=\"{}\" y=\"{}\">bars: share right per bin (count above); dots: mean score; {} samples</text>",
        LEFT,
        TOP + SIDE + 48.0,
        c.samples
    );
    s.push_str("</svg>\n");
    s
}

/// A confusion matrix picture: a row per true class, a column per published class and
/// unknown, each cell shaded by its share of the row.
pub fn confusion(classes: &[String], confusion: &[Vec<u64>]) -> String {
    let n = classes.len();
    let cell = 48.0;
    let left = 120.0;
    let top = 120.0;
    let size_w = left + cell * (n as f64 + 1.0) + 20.0;
    let size_h = top + cell * n as f64 + 20.0;
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{size_w}\" height=\"{size_h}\" font-family=\"sans-serif\" font-size=\"11\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n"
    );
    let mut cols: Vec<String> = classes.to_vec();
    cols.push("unknown".into());
    for (j, c) in cols.iter().enumerate() {
        let x = left + cell * j as f64 + cell / 2.0;
        s.push_str(&format!(
            "<text x=\"{x}\" y=\"{}\" transform=\"rotate(-45 {x} {})\">{}</text>\n",
            top - 6.0,
            top - 6.0,
            escape(c)
        ));
    }
    for (i, row) in confusion.iter().enumerate() {
        let total: u64 = row.iter().sum::<u64>().max(1);
        let y = top + cell * i as f64;
        s.push_str(&format!(
            "<text x=\"{}\" y=\"{}\" text-anchor=\"end\">{}</text>\n",
            left - 6.0,
            y + cell / 2.0 + 4.0,
            escape(classes.get(i).map(String::as_str).unwrap_or("?"))
        ));
        for (j, v) in row.iter().enumerate() {
            let f = *v as f64 / total as f64;
            let shade = (255.0 * (1.0 - f)) as u8;
            let x = left + cell * j as f64;
            s.push_str(&format!(
                "<rect x=\"{x}\" y=\"{y}\" width=\"{cell}\" height=\"{cell}\" fill=\"rgb({shade},{shade},255)\" stroke=\"#999\"/>\n<text x=\"{}\" y=\"{}\" text-anchor=\"middle\" fill=\"{}\">{:.0}</text>\n",
                x + cell / 2.0,
                y + cell / 2.0 + 4.0,
                if f > 0.5 { "white" } else { "black" },
                100.0 * f
            ));
        }
    }
    s.push_str("</svg>\n");
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plots_are_svg_with_their_figures() {
        let r = Ranking::of(vec![(0.9, true), (0.8, false), (0.7, true)], 3);
        let s = precision_recall(&r, &[("mug & co", &r)], Some(0.75));
        assert!(s.starts_with("<svg") && s.trim_end().ends_with("</svg>"));
        assert!(s.contains("mug &amp; co AP 0.56"));
        assert!(s.contains("score &gt;= 0.75: P 0.50 R 0.33"));
        let c = Calibration::of([(0.95, true), (0.55, false)], 10);
        let s = reliability(&c, "test");
        assert!(s.contains("ECE 0.300"));
        assert_eq!(s.matches("<rect x=").count(), 3); // frame + 2 bins
    }

    #[test]
    fn confusion_plot_has_a_cell_per_class_pair() {
        let names = ["a<b", "c"].map(String::from);
        let s = confusion(&names, &[vec![3, 1, 0], vec![0, 0, 2]]);
        assert!(s.starts_with("<svg") && s.trim_end().ends_with("</svg>"));
        // Background + 2 rows x 3 columns (the last: unknown).
        assert_eq!(s.matches("<rect").count(), 1 + 6);
        assert!(s.contains(">a&lt;b</text>") && s.contains(">unknown</text>"));
        // Row a: 75 % and 25 %; row c: all unknown.
        assert!(s.contains(">75</text>") && s.contains(">25</text>") && s.contains(">100</text>"));
    }
}
