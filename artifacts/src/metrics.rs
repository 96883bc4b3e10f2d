//! The `metrics` artifact: `metrics.json` (per view and mean rendering
//! metrics, geometry scores, efficiency) and `metrics.md` (the same as
//! markdown tables shaped like the paper's).
//!
//! Top-level keys: `psnr`, `ssim`, `lpips` (means over the test views),
//! `precision`, `recall`, `f1`, `num_gaussians`, `model_bytes`; `views`
//! holds the per-view values. Beside the geometry scores the oracle row
//! (`urbangs_engine::metrics::oracle`): `precision_oracle`,
//! `recall_oracle`, `f1_oracle` of the mesh the same extraction makes from
//! the exact depth of the same views, and `f1_over_oracle` = F1 / F1_oracle. A value that could not be measured is `null`
//! with the reason in `notes` (LPIPS without its weights is absent, never
//! 0). An image identical to its reference has infinite PSNR, which JSON
//! cannot hold: that view's `psnr` is `null` and the mean skips it, with a
//! note. With a partition plan, `seams` holds the seamlessness check:
//! PSNR in a band along the projected block boundaries vs away from them
//! (`urbangs_engine::partition::seams`).

use std::path::Path;

use serde::{Deserialize, Serialize};
use urbangs_engine::metrics::error_map::MissBands;
use urbangs_engine::metrics::geometry::GeometryReport;
use urbangs_engine::metrics::image::ViewScores;
use urbangs_engine::metrics::oracle::f1_over_oracle;
use urbangs_engine::partition::seams::{SeamOutcome, SeamScore};

pub const KIND: &str = "metrics";
pub const SCHEMA_VERSION: u32 = 1;
pub const JSON_FILE: &str = "metrics.json";
pub const TABLE_FILE: &str = "metrics.md";

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ViewMetrics {
    pub name: String,
    pub psnr: Option<f64>,
    pub ssim: Option<f64>,
    pub lpips: Option<f64>,
}

impl ViewMetrics {
    pub fn new(name: &str, s: &ViewScores) -> ViewMetrics {
        ViewMetrics {
            name: name.to_owned(),
            psnr: Some(s.psnr),
            ssim: Some(s.ssim),
            lpips: s.lpips,
        }
    }
}

/// Wall time and peak memory of one stage, from the run records.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StageCost {
    pub stage: String,
    pub wall_s: f64,
    pub peak_rss_bytes: Option<u64>,
}

/// Band vs away PSNR of one test view that straddles a block boundary.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SeamView {
    pub name: String,
    pub band_pixels: u64,
    pub away_pixels: u64,
    pub psnr_band: f64,
    pub psnr_away: f64,
    /// The reference model (never partitioned) on the same pixels.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference: Option<BandAway>,
}

impl SeamView {
    /// The scores of view `name`, and the reference model's on its pixels.
    fn new(name: &str, s: &SeamScore, reference: Option<&SeamScore>) -> SeamView {
        SeamView {
            name: name.to_owned(),
            band_pixels: s.band_pixels as u64,
            away_pixels: s.away_pixels as u64,
            psnr_band: s.psnr_band,
            psnr_away: s.psnr_away,
            reference: reference.map(|r| BandAway {
                psnr_band: r.psnr_band,
                psnr_away: r.psnr_away,
            }),
        }
    }
}

/// PSNR in the boundary band and away from it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct BandAway {
    pub psnr_band: f64,
    pub psnr_away: f64,
}

/// The seamlessness check of a merged model over the test views.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Seams {
    /// Band half-width as a fraction of the image width.
    pub band_fraction: f64,
    /// Where the per-pixel surface points come from: `gt` depth maps or the
    /// model's `rendered` depth.
    pub depth: String,
    pub views: Vec<SeamView>,
    /// Means over `views` (absent when no test view straddles a boundary).
    pub psnr_band: Option<f64>,
    pub psnr_away: Option<f64>,
    /// Means of the views' `reference` scores: the same band and away
    /// pixels rendered by a model that was never partitioned. Boundaries
    /// can run through content that is hard for any model; the seam is what
    /// the merged model's band loses beyond the reference's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference: Option<BandAway>,
    /// Test views that see (almost) only one block.
    pub not_straddling: Vec<String>,
}

impl Seams {
    /// An empty check with a band of `band_fraction` of the image width.
    pub fn new(band_fraction: f64) -> Seams {
        Seams {
            band_fraction,
            ..Default::default()
        }
    }

    /// Adds what the check found for view `name`, whose surface depth came
    /// from `depth` (`depth` lists each source once, in order).
    pub fn add(&mut self, name: &str, outcome: SeamOutcome, depth: &str) {
        let mut sources: Vec<&str> = self.depth.split('+').filter(|d| !d.is_empty()).collect();
        if !sources.contains(&depth) {
            sources.push(depth);
            sources.sort_unstable();
            self.depth = sources.join("+");
        }
        match outcome {
            SeamOutcome::Straddles { score, reference } => {
                self.views
                    .push(SeamView::new(name, &score, reference.as_ref()))
            }
            SeamOutcome::OneBlock => self.not_straddling.push(name.to_owned()),
        }
    }

    /// Fills the means from `views`.
    pub fn summarise(mut self) -> Seams {
        self.psnr_band = mean(self.views.iter().map(|v| Some(v.psnr_band)));
        self.psnr_away = mean(self.views.iter().map(|v| Some(v.psnr_away)));
        // Only when every view has its reference score, so both means run
        // over the same views.
        let all = self.views.iter().all(|v| v.reference.is_some());
        let on_reference =
            |f: fn(&BandAway) -> f64| mean(self.views.iter().map(|v| v.reference.as_ref().map(f)));
        self.reference = match (
            all,
            on_reference(|r| r.psnr_band),
            on_reference(|r| r.psnr_away),
        ) {
            (true, Some(psnr_band), Some(psnr_away)) => Some(BandAway {
                psnr_band,
                psnr_away,
            }),
            _ => None,
        };
        self
    }

    /// One line for the log: how many of `test_views` straddle, and the
    /// (summarised) means.
    pub fn summary_line(&self, test_views: usize) -> String {
        format!(
            "seams: {} of {test_views} test views straddle a block boundary; PSNR band {} vs away {}{}",
            self.views.len(),
            cell(self.psnr_band, 4),
            cell(self.psnr_away, 4),
            match (self.reference, self.excess_deficit()) {
                (Some(r), Some(d)) => format!(
                    "; the reference model on the same pixels: band {} vs away {} (excess band deficit {d:+.2} dB)",
                    cell(Some(r.psnr_band), 4),
                    cell(Some(r.psnr_away), 4)
                ),
                _ => String::new(),
            }
        )
    }

    /// How many dB the band falls further behind the rest than it does for
    /// the reference model: `(away − band) − (away_ref − band_ref)`.
    pub fn excess_deficit(&self) -> Option<f64> {
        let (band, away, r) = (self.psnr_band?, self.psnr_away?, self.reference?);
        Some((away - band) - (r.psnr_away - r.psnr_band))
    }
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    pub psnr: Option<f64>,
    pub ssim: Option<f64>,
    pub lpips: Option<f64>,
    pub precision: Option<f64>,
    pub recall: Option<f64>,
    pub f1: Option<f64>,
    /// The threshold the geometry scores use (scene units).
    pub dtau: Option<f64>,
    /// The oracle row: the mesh's extraction run on the exact depth maps of
    /// the same views, scored the same way (absent without GT depth).
    #[serde(default)]
    pub precision_oracle: Option<f64>,
    #[serde(default)]
    pub recall_oracle: Option<f64>,
    #[serde(default)]
    pub f1_oracle: Option<f64>,
    /// `f1 / f1_oracle`: the share of what the protocol allows that the
    /// model's mesh reaches.
    #[serde(default)]
    pub f1_over_oracle: Option<f64>,
    /// Shares of the mesh samples by how far they miss the GT (in dTau):
    /// `within_2 + within_4 + within_10 + beyond_10 = 1 − precision`.
    #[serde(default)]
    pub precision_misses: Option<MissBands>,
    pub num_gaussians: Option<u64>,
    pub model_bytes: Option<u64>,
    pub views: Vec<ViewMetrics>,
    #[serde(default)]
    pub stages: Vec<StageCost>,
    #[serde(default)]
    pub notes: Vec<String>,
    /// Seamlessness check; only when the metrics stage was given a plan.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seams: Option<Seams>,
}

fn mean(values: impl Iterator<Item = Option<f64>>) -> Option<f64> {
    let v: Vec<f64> = values.flatten().filter(|x| x.is_finite()).collect();
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

impl Metrics {
    /// Per-view values (PSNR may be `+∞` here) and their means.
    pub fn from_views(mut views: Vec<ViewMetrics>) -> Metrics {
        let mut notes = Vec::new();
        for v in &mut views {
            if v.psnr.is_some_and(|p| p.is_infinite()) {
                notes.push(format!(
                    "view {}: identical to its reference (PSNR = inf, written as null, left out of the mean)",
                    v.name
                ));
                v.psnr = None;
            }
        }
        Metrics {
            psnr: mean(views.iter().map(|v| v.psnr)),
            ssim: mean(views.iter().map(|v| v.ssim)),
            lpips: mean(views.iter().map(|v| v.lpips)),
            views,
            notes,
            ..Default::default()
        }
    }

    /// Fills precision, recall, F1 and dTau, with a note on the ICP
    /// alignment when it ran.
    pub fn set_geometry(&mut self, r: &GeometryReport) {
        self.precision = Some(r.precision);
        self.recall = Some(r.recall);
        self.f1 = Some(r.f1);
        self.dtau = Some(r.dtau);
        self.precision_misses = Some(r.precision_misses);
        if let Some(s) = &r.icp {
            self.notes.push(format!(
                "icp: mesh aligned to the GT with scale {:.6}, translation {:?}",
                s.scale, s.translation
            ));
        }
    }

    /// Fills the oracle row from the oracle mesh's scores, and the ratio
    /// once [`Self::set_geometry`] has filled F1.
    pub fn set_oracle(&mut self, r: &GeometryReport) {
        self.precision_oracle = Some(r.precision);
        self.recall_oracle = Some(r.recall);
        self.f1_oracle = Some(r.f1);
        self.f1_over_oracle = self.f1.and_then(|f1| f1_over_oracle(f1, r.f1));
    }

    /// Adds the (summarised) seam check, with a note when no test view
    /// straddles a block boundary.
    pub fn add_seams(&mut self, seams: Seams) {
        if seams.views.is_empty() {
            self.notes.push(
                "seams: no test view straddles a block boundary (band or away region under 1 % of the view)"
                    .into(),
            );
        }
        self.seams = Some(seams);
    }

    /// One line for the log: the means over the test views.
    pub fn summary_line(&self) -> String {
        format!(
            "{} test views: PSNR {} SSIM {} LPIPS {}; P {} R {} F1 {} (oracle F1 {}, F1/oracle {})",
            self.views.len(),
            cell(self.psnr, 4),
            cell(self.ssim, 4),
            cell(self.lpips, 4),
            cell(self.precision, 4),
            cell(self.recall, 4),
            cell(self.f1, 4),
            cell(self.f1_oracle, 4),
            cell(self.f1_over_oracle, 4)
        )
    }

    pub fn write(&self, dir: &Path, label: &str) -> std::io::Result<()> {
        let json = serde_json::to_string_pretty(self).expect("metrics serialise");
        std::fs::write(dir.join(JSON_FILE), json)?;
        let mut md = markdown_summary(&[(label, self)]);
        if let Some(b) = &self.precision_misses {
            md.push('\n');
            md.push_str(&markdown_misses(b));
        }
        md.push('\n');
        md.push_str(&markdown_views(self));
        if let Some(seams) = &self.seams {
            md.push('\n');
            md.push_str(&markdown_seams(seams));
        }
        std::fs::write(dir.join(TABLE_FILE), md)
    }

    pub fn read(dir: &Path) -> Result<Metrics, String> {
        let p = dir.join(JSON_FILE);
        let text = std::fs::read_to_string(&p).map_err(|e| format!("{}: {e}", p.display()))?;
        serde_json::from_str(&text).map_err(|e| format!("{}: {e}", p.display()))
    }
}

fn cell(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "—".to_string(), |x| format!("{x:.digits$}"))
}

/// One row per run: the rendering, geometry and efficiency columns of the
/// paper's tables (`—` where a value is absent).
pub fn markdown_summary(rows: &[(&str, &Metrics)]) -> String {
    let mut s = String::from(
        "| Scene | PSNR ↑ | SSIM ↑ | LPIPS ↓ | P ↑ | R ↑ | F1 ↑ | F1 oracle | F1 / oracle ↑ | #GS (M) | Size (MB) |\n\
         | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |\n",
    );
    for (label, m) in rows {
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            label.replace('|', "\\|"),
            cell(m.psnr, 2),
            cell(m.ssim, 3),
            cell(m.lpips, 3),
            cell(m.precision, 3),
            cell(m.recall, 3),
            cell(m.f1, 3),
            cell(m.f1_oracle, 3),
            cell(m.f1_over_oracle, 3),
            cell(m.num_gaussians.map(|n| n as f64 / 1e6), 3),
            cell(m.model_bytes.map(|b| b as f64 / 1e6), 1),
        ));
    }
    s
}

/// How far the mesh samples that miss the GT miss it (shares of all samples).
pub fn markdown_misses(b: &MissBands) -> String {
    let pct = |v: f64| format!("{:.1} %", 100.0 * v);
    format!(
        "Precision misses, as shares of all mesh samples, by distance to the nearest GT point:\n\n\
         | 1–2 dTau | 2–4 dTau | 4–10 dTau | ≥ 10 dTau |\n| ---: | ---: | ---: | ---: |\n| {} | {} | {} | {} |\n",
        pct(b.within_2),
        pct(b.within_4),
        pct(b.within_10),
        pct(b.beyond_10)
    )
}

/// Per-view rendering metrics of one run.
pub fn markdown_views(m: &Metrics) -> String {
    let mut s =
        String::from("| View | PSNR ↑ | SSIM ↑ | LPIPS ↓ |\n| --- | ---: | ---: | ---: |\n");
    for v in &m.views {
        s.push_str(&format!(
            "| {} | {} | {} | {} |\n",
            v.name.replace('|', "\\|"),
            cell(v.psnr, 2),
            cell(v.ssim, 4),
            cell(v.lpips, 4)
        ));
    }
    s
}

/// The seamlessness table: band vs away PSNR per straddling view.
pub fn markdown_seams(s: &Seams) -> String {
    let with_ref = s.reference.is_some();
    let mut md = format!(
        "Seamlessness: PSNR within {:.1} % of the image width of a projected block boundary \
         (band) vs the rest of the surface (away), {} depth{}.\n\n\
         | View | band px | away px | PSNR band ↑ | PSNR away ↑ |{}\n| --- | ---: | ---: | ---: | ---: |{}\n",
        100.0 * s.band_fraction,
        s.depth,
        if with_ref {
            "; the reference model (never partitioned) on the same pixels"
        } else {
            ""
        },
        if with_ref {
            " reference band | reference away |"
        } else {
            ""
        },
        if with_ref { " ---: | ---: |" } else { "" },
    );
    let ref_cells = |r: Option<BandAway>| match (with_ref, r) {
        (false, _) => String::new(),
        (true, r) => format!(
            " {} | {} |",
            cell(r.map(|r| r.psnr_band), 2),
            cell(r.map(|r| r.psnr_away), 2)
        ),
    };
    for v in &s.views {
        md.push_str(&format!(
            "| {} | {} | {} | {:.2} | {:.2} |{}\n",
            v.name.replace('|', "\\|"),
            v.band_pixels,
            v.away_pixels,
            v.psnr_band,
            v.psnr_away,
            ref_cells(v.reference)
        ));
    }
    md.push_str(&format!(
        "| mean | | | {} | {} |{}\n",
        cell(s.psnr_band, 2),
        cell(s.psnr_away, 2),
        ref_cells(s.reference)
    ));
    if let Some(d) = s.excess_deficit() {
        md.push_str(&format!(
            "\nExcess band deficit over the reference model: {d:+.2} dB (positive: the band trails the \
             rest by more than the reference's band does, a seam).\n"
        ));
    }
    if !s.not_straddling.is_empty() {
        md.push_str(&format!(
            "\nNot straddling a boundary: {}\n",
            s.not_straddling.join(", ")
        ));
    }
    md
}

#[cfg(test)]
mod tests {
    use super::*;

    fn view(name: &str, psnr: f64, lpips: Option<f64>) -> ViewMetrics {
        ViewMetrics {
            name: name.into(),
            psnr: Some(psnr),
            ssim: Some(0.9),
            lpips,
        }
    }

    #[test]
    fn means_skip_infinite_psnr_and_missing_lpips_stays_absent() {
        let m = Metrics::from_views(vec![
            view("a", 20.0, None),
            view("b", 30.0, None),
            view("c", f64::INFINITY, None),
        ]);
        assert_eq!(m.psnr, Some(25.0));
        assert_eq!(m.lpips, None);
        assert_eq!(m.views[2].psnr, None);
        assert_eq!(m.notes.len(), 1);
        let json: serde_json::Value = serde_json::to_value(&m).unwrap();
        for key in [
            "psnr",
            "ssim",
            "lpips",
            "precision",
            "recall",
            "f1",
            "f1_oracle",
            "f1_over_oracle",
            "num_gaussians",
            "model_bytes",
        ] {
            assert!(json.get(key).is_some(), "missing key {key}");
        }
        assert!(json["lpips"].is_null());
    }

    #[test]
    fn the_oracle_row_and_its_ratio() {
        let report = |f1: f64| GeometryReport {
            dtau: 0.5,
            precision: f1,
            recall: f1,
            f1,
            chamfer_l1: 0.1,
            n_pred: 10,
            n_gt: 10,
            icp: None,
            precision_misses: Default::default(),
        };
        let mut m = Metrics::default();
        m.set_geometry(&report(0.45));
        m.set_oracle(&report(0.9));
        assert_eq!(m.f1_oracle, Some(0.9));
        assert_eq!(m.precision_oracle, Some(0.9));
        assert!((m.f1_over_oracle.unwrap() - 0.5).abs() < 1e-15);
        // An oracle of 0 gives no ratio rather than infinity.
        m.set_oracle(&report(0.0));
        assert_eq!(m.f1_over_oracle, None);
        // Old metrics.json files without the oracle keys still read.
        let old: Metrics = serde_json::from_str(
            r#"{"psnr": 20.0, "ssim": null, "lpips": null,
            "precision": null, "recall": null, "f1": null, "dtau": null, "num_gaussians": null,
            "model_bytes": null, "views": []}"#,
        )
        .unwrap();
        assert_eq!(old.f1_oracle, None);
    }

    #[test]
    fn write_read_and_tables() {
        let dir = tempfile::tempdir().unwrap();
        let mut m = Metrics::from_views(vec![view("v|1", 25.123, Some(0.2))]);
        m.f1 = Some(0.5);
        m.f1_oracle = Some(0.8);
        m.f1_over_oracle = Some(0.625);
        m.num_gaussians = Some(2_450_000);
        m.model_bytes = Some(600_000_000);
        m.write(dir.path(), "synthetic").unwrap();
        assert_eq!(Metrics::read(dir.path()).unwrap(), m);
        let md = std::fs::read_to_string(dir.path().join(TABLE_FILE)).unwrap();
        assert!(
            md.contains("| synthetic | 25.12 | 0.900 | 0.200 | — | — | 0.500 | 0.800 | 0.625 | 2.450 | 600.0 |"),
            "{md}"
        );
        assert!(md.contains("| v\\|1 | 25.12 | 0.9000 | 0.2000 |"), "{md}");
        assert!(!md.contains("Seamlessness"));

        m.seams = Some(
            Seams {
                band_fraction: 0.03,
                depth: "gt".into(),
                views: vec![
                    SeamView {
                        name: "a".into(),
                        band_pixels: 10,
                        away_pixels: 90,
                        psnr_band: 20.0,
                        psnr_away: 22.0,
                        reference: None,
                    },
                    SeamView {
                        name: "b".into(),
                        band_pixels: 5,
                        away_pixels: 95,
                        psnr_band: 24.0,
                        psnr_away: 23.0,
                        reference: None,
                    },
                ],
                not_straddling: vec!["c".into()],
                ..Default::default()
            }
            .summarise(),
        );
        m.write(dir.path(), "synthetic").unwrap();
        assert_eq!(Metrics::read(dir.path()).unwrap(), m);
        let md = std::fs::read_to_string(dir.path().join(TABLE_FILE)).unwrap();
        assert!(md.contains("| mean | | | 22.00 | 22.50 |"), "{md}");
        assert!(md.contains("Not straddling a boundary: c"), "{md}");
        assert!(!md.contains("reference"), "{md}");

        // With the reference model on the same pixels.
        let mut seams = m.seams.take().unwrap();
        for (v, (band, away)) in seams.views.iter_mut().zip([(21.0, 22.0), (23.0, 23.5)]) {
            v.reference = Some(BandAway {
                psnr_band: band,
                psnr_away: away,
            });
        }
        let seams = seams.summarise();
        assert_eq!(
            seams.reference,
            Some(BandAway {
                psnr_band: 22.0,
                psnr_away: 22.75
            })
        );
        // Merged: away − band = 0.5; reference: 0.75.
        assert!((seams.excess_deficit().unwrap() + 0.25).abs() < 1e-12);
        m.seams = Some(seams);
        m.write(dir.path(), "synthetic").unwrap();
        assert_eq!(Metrics::read(dir.path()).unwrap(), m);
        let md = std::fs::read_to_string(dir.path().join(TABLE_FILE)).unwrap();
        assert!(
            md.contains("| mean | | | 22.00 | 22.50 | 22.00 | 22.75 |"),
            "{md}"
        );
        assert!(
            md.contains("| a | 10 | 90 | 20.00 | 22.00 | 21.00 | 22.00 |"),
            "{md}"
        );
        assert!(md.contains("reference model: -0.25 dB"), "{md}");
    }
}
