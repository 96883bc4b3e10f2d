//! Small hand-written SVG line plots for the run report (training curves):
//! linear or logarithmic y axis, "nice" ticks, a legend, one `<path>` per
//! series. Hand-written rather than a plotting crate because the report
//! needs a few line charts and inline SVG text, nothing more.

use std::fmt::Write as _;

use super::html::escape;

/// Colour-blind-safe palette (Paul Tol's "bright").
const COLOURS: [&str; 7] = [
    "#4477aa", "#ee6677", "#228833", "#ccbb44", "#66ccee", "#aa3377", "#bbbbbb",
];
/// Points kept per series; longer curves are thinned evenly.
const MAX_POINTS: usize = 1500;

pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
}

/// An SVG line chart. Points with non-finite values (or values ≤ 0 on a
/// log axis) are dropped; an empty plot says so instead of drawing axes
/// around nothing.
pub fn line_plot(title: &str, x_label: &str, series: &[Series], log_y: bool) -> String {
    let (w, h) = (600.0f64, 300.0f64);
    let (left, right, top, bottom) = (64.0, 16.0, 28.0, 40.0);
    let ty = |y: f64| if log_y { y.log10() } else { y };
    let clean: Vec<Vec<(f64, f64)>> = series
        .iter()
        .map(|s| {
            let v: Vec<(f64, f64)> = s
                .points
                .iter()
                .copied()
                .filter(|&(x, y)| x.is_finite() && y.is_finite() && (!log_y || y > 0.0))
                .map(|(x, y)| (x, ty(y)))
                .collect();
            thin(v)
        })
        .collect();
    let all = || clean.iter().flatten();
    let mut svg = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" class=\"plot\" viewBox=\"0 0 {w} {h}\" \
         font-family=\"sans-serif\" font-size=\"11\" role=\"img\" aria-label=\"{t}\">\n\
         <rect width=\"{w}\" height=\"{h}\" fill=\"white\"/>\n\
         <text x=\"{left}\" y=\"17\" font-size=\"13\" font-weight=\"bold\">{t}</text>\n",
        t = escape(title)
    );
    if all().next().is_none() {
        let _ = writeln!(
            svg,
            "<text x=\"{}\" y=\"{}\" text-anchor=\"middle\" fill=\"#888\">no data</text>\n</svg>",
            w / 2.0,
            h / 2.0
        );
        return svg;
    }
    let (x0, x1) = bounds(all().map(|p| p.0));
    let (y0, y1) = bounds(all().map(|p| p.1));
    let (pw, ph) = (w - left - right, h - top - bottom);
    let sx = |x: f64| left + (x - x0) / (x1 - x0) * pw;
    let sy = |y: f64| top + ph - (y - y0) / (y1 - y0) * ph;
    // Grid and ticks.
    for t in ticks(x0, x1) {
        let x = sx(t);
        let _ = writeln!(
            svg,
            "<line x1=\"{x:.1}\" y1=\"{top}\" x2=\"{x:.1}\" y2=\"{:.1}\" stroke=\"#eee\"/>\
             <text x=\"{x:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>",
            top + ph,
            top + ph + 14.0,
            label(t)
        );
    }
    let yt = if log_y {
        (y0.floor() as i64..=y1.ceil() as i64)
            .map(|e| e as f64)
            .filter(|&e| e >= y0 - 1e-9 && e <= y1 + 1e-9)
            .collect()
    } else {
        ticks(y0, y1)
    };
    for t in yt {
        let y = sy(t);
        let text = if log_y {
            label(10f64.powf(t))
        } else {
            label(t)
        };
        let _ = writeln!(
            svg,
            "<line x1=\"{left}\" y1=\"{y:.1}\" x2=\"{:.1}\" y2=\"{y:.1}\" stroke=\"#eee\"/>\
             <text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">{text}</text>",
            left + pw,
            left - 4.0,
            y + 4.0
        );
    }
    let _ = writeln!(
        svg,
        "<rect x=\"{left}\" y=\"{top}\" width=\"{pw}\" height=\"{ph}\" fill=\"none\" stroke=\"#999\"/>\n\
         <text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}{}</text>",
        left + pw / 2.0,
        h - 6.0,
        escape(x_label),
        if log_y { " (log y)" } else { "" }
    );
    for (i, (s, pts)) in series.iter().zip(&clean).enumerate() {
        if pts.is_empty() {
            continue;
        }
        let colour = COLOURS[i % COLOURS.len()];
        let mut d = String::new();
        for (j, &(x, y)) in pts.iter().enumerate() {
            let _ = write!(
                d,
                "{}{:.1},{:.1}",
                if j == 0 { "M" } else { " L" },
                sx(x),
                sy(y)
            );
        }
        let _ = writeln!(
            svg,
            "<path d=\"{d}\" fill=\"none\" stroke=\"{colour}\" stroke-width=\"1.5\"><title>{}</title></path>",
            escape(&s.name)
        );
        // Legend, top right, one line per series.
        let ly = top + 12.0 + 14.0 * i as f64;
        let lx = left + pw - 150.0;
        let _ = writeln!(
            svg,
            "<line x1=\"{lx:.1}\" y1=\"{:.1}\" x2=\"{:.1}\" y2=\"{:.1}\" stroke=\"{colour}\" stroke-width=\"3\"/>\
             <text x=\"{:.1}\" y=\"{ly:.1}\">{}</text>",
            ly - 4.0,
            lx + 16.0,
            ly - 4.0,
            lx + 20.0,
            escape(&s.name)
        );
    }
    svg.push_str("</svg>\n");
    svg
}

/// Every `k`-th point (and the last), so a plot stays small.
fn thin(v: Vec<(f64, f64)>) -> Vec<(f64, f64)> {
    if v.len() <= MAX_POINTS {
        return v;
    }
    let k = v.len().div_ceil(MAX_POINTS);
    let last = *v.last().expect("non-empty");
    let mut out: Vec<(f64, f64)> = v.into_iter().step_by(k).collect();
    if out.last() != Some(&last) {
        out.push(last);
    }
    out
}

/// Min and max, widened when they coincide.
fn bounds(v: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = v.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
        (a.min(x), b.max(x))
    });
    if hi - lo > 1e-12 * lo.abs().max(1.0) {
        (lo, hi)
    } else {
        (lo - 0.5, hi + 0.5)
    }
}

/// Ticks at 1, 2 or 5 × 10^k inside `[lo, hi]`, about five of them.
pub fn ticks(lo: f64, hi: f64) -> Vec<f64> {
    let raw = (hi - lo) / 5.0;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    (first..=last).map(|i| i as f64 * step).collect()
}

/// Short tick label: integers as integers, otherwise up to 4 significant
/// digits.
fn label(v: f64) -> String {
    if v == 0.0 {
        return "0".into();
    }
    let a = v.abs();
    if (1e-3..1e6).contains(&a) {
        if (v - v.round()).abs() < 1e-9 * a.max(1.0) {
            format!("{}", v.round() as i64)
        } else {
            let digits = (3 - a.log10().floor() as i32).clamp(0, 6) as usize;
            let s = format!("{v:.digits$}");
            s.trim_end_matches('0').trim_end_matches('.').to_string()
        }
    } else {
        format!("{v:.1e}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_inside() {
        assert_eq!(
            ticks(0.0, 1000.0),
            vec![0.0, 200.0, 400.0, 600.0, 800.0, 1000.0]
        );
        let t = ticks(13.2, 17.9);
        assert_eq!(t, vec![14.0, 15.0, 16.0, 17.0]);
        assert_eq!(label(0.05), "0.05");
        assert_eq!(label(3000.0), "3000");
        assert_eq!(label(2.5e-5), "2.5e-5");
    }

    #[test]
    fn plot_draws_one_path_per_series_and_survives_empty_input() {
        let s = vec![
            Series {
                name: "loss <total>".into(),
                points: (1..=5000).map(|i| (i as f64, 1.0 / i as f64)).collect(),
            },
            Series {
                name: "zero".into(),
                points: vec![(1.0, 0.0), (2.0, f64::NAN)],
            },
        ];
        let svg = line_plot("losses", "iteration", &s, true);
        assert_eq!(
            svg.matches("<path").count(),
            1,
            "the zero series vanishes on log y"
        );
        assert!(svg.contains("loss &lt;total&gt;"));
        assert!(svg.matches(" L").count() <= MAX_POINTS + 1);
        let empty = line_plot("nothing", "iteration", &[], false);
        assert!(empty.contains("no data") && !empty.contains("<path"));
    }
}
