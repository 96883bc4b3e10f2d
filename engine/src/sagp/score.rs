//! Importance scores: SAGP (paper §3.3) and the ablation baselines.
//!
//! SAGP: `S_i = φ_i · τ_i · w_v,i` with
//! * `φ_i = r_i / max_{j ∈ cell} r_j`, `r` the ray-intersection counts the
//!   rasteriser accumulated over the training views;
//! * `τ_i = sigmoid(a_i)`, the opacity;
//! * `w_v,i = min(v_i / θ_local, 1)^κ`, `θ_local` the `t`-th percentile of
//!   the volumes in the cell.
//!
//! Sparse cells. `ℓ = λ (V/N)^{1/3}` makes a cell hold `1.7 λ³/1.2³ ≈ 1.7`
//! Gaussians on average over the whole bounding box, so outside dense
//! surfaces many cells hold a handful — too few for a 90th percentile or a
//! meaningful max (a lone Gaussian would always be its own maximum, `φ = 1`,
//! and never prunable). A cell with fewer than `min_cell_count` Gaussians
//! therefore takes its statistics (`θ_local` and `max r`) from its 3×3×3
//! neighbourhood of occupied cells, and if that is still below the minimum,
//! from the whole model. The neighbourhood gathers at most 27 cells, and a
//! cell is gathered by at most 26 sparse neighbours, so the cost stays
//! linear.
//!
//! Volumes are `exp(Σ log s)`, the product of the three axis scales: the
//! constant `4π/3` of the ellipsoid volume cancels in every ratio used here.
//!
//! Baselines: `lightgaussian` `(v / V_ref)^β · Σ(α·T)` with `V_ref` the
//! global 90th-percentile volume (a global constant, so it rescales but
//! never reorders the scores — a fraction prunes the same Gaussians for any
//! `V_ref`); `lwp` `α·φ + β·τ + γ·w_v`; `opacity` `τ`.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::grid::CellGrid;
use crate::gaussians::sigmoid;

/// Parameters of the SAGP score (paper defaults).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, clap::Args)]
pub struct SagpParams {
    /// SAGP cell-size factor λ of ℓ = λ (V/N)^(1/3)
    #[arg(long, default_value_t = 1.2)]
    pub lambda: f64,
    /// SAGP percentile t of the cell volumes, in [0, 1]
    #[arg(long, default_value_t = 0.9)]
    pub percentile: f64,
    /// SAGP sub-linear volume exponent κ
    #[arg(long, default_value_t = 0.5)]
    pub kappa: f64,
    /// Cells with fewer Gaussians take their statistics from their 3×3×3 neighbourhood (then the whole model)
    // Ten: a 90th percentile needs about ten samples to differ from the
    // maximum.
    #[arg(long, default_value_t = 10)]
    pub min_cell_count: usize,
}

impl Default for SagpParams {
    fn default() -> Self {
        crate::config::defaults()
    }
}

impl SagpParams {
    /// The parameters if they are in range (a count below 1 means 1).
    pub fn checked(&self) -> Result<SagpParams, String> {
        if !(self.lambda > 0.0 && self.lambda.is_finite()) {
            return Err(format!(
                "lambda must be a positive number, got {}",
                self.lambda
            ));
        }
        if !(0.0..=1.0).contains(&self.percentile) {
            return Err(format!(
                "percentile must be in [0, 1], got {}",
                self.percentile
            ));
        }
        if !(self.kappa >= 0.0 && self.kappa.is_finite()) {
            return Err(format!("kappa must be a number ≥ 0, got {}", self.kappa));
        }
        Ok(SagpParams {
            min_cell_count: self.min_cell_count.max(1),
            ..self.clone()
        })
    }
}

/// Bad model or statistics buffers (they come from files: never a panic).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScoreError {
    #[error("{what} has {got} values, expected {want} for {n} Gaussians")]
    Length {
        what: &'static str,
        got: usize,
        want: usize,
        n: usize,
    },
    #[error("Gaussian {index}: {what} is not finite ({value})")]
    NonFinite {
        what: &'static str,
        index: usize,
        value: f32,
    },
    #[error("Gaussian {index}: {what} is negative ({value}); counts and sums of α·T are ≥ 0")]
    Negative {
        what: &'static str,
        index: usize,
        value: f32,
    },
}

/// What the scores need from a model and the rasteriser's statistics;
/// plain slices so the scoring is independent of the model and rasteriser
/// types.
#[derive(Clone, Copy, Debug)]
pub struct ScoreInputs<'a> {
    /// `3N` centres.
    pub means: &'a [f32],
    /// `3N` natural-log axis scales.
    pub log_scales: &'a [f32],
    /// `N` opacity logits.
    pub opacity_logits: &'a [f32],
    /// `N` ray-intersection counts `r_i`.
    pub hits: &'a [f32],
}

impl ScoreInputs<'_> {
    pub fn len(&self) -> usize {
        self.opacity_logits.len()
    }

    pub fn is_empty(&self) -> bool {
        self.opacity_logits.is_empty()
    }

    /// Checks lengths and values.
    pub fn validate(&self) -> Result<(), ScoreError> {
        let n = self.len();
        check_len("means", self.means.len(), 3 * n, n)?;
        check_len("log_scales", self.log_scales.len(), 3 * n, n)?;
        check_len("hits", self.hits.len(), n, n)?;
        check_finite("mean", self.means, 3)?;
        check_finite("log scale", self.log_scales, 3)?;
        check_finite("opacity logit", self.opacity_logits, 1)?;
        check_non_negative("hit count", self.hits)
    }
}

fn check_len(what: &'static str, got: usize, want: usize, n: usize) -> Result<(), ScoreError> {
    if got == want {
        Ok(())
    } else {
        Err(ScoreError::Length { what, got, want, n })
    }
}

fn check_finite(what: &'static str, v: &[f32], width: usize) -> Result<(), ScoreError> {
    match v.iter().position(|x| !x.is_finite()) {
        None => Ok(()),
        Some(k) => Err(ScoreError::NonFinite {
            what,
            index: k / width,
            value: v[k],
        }),
    }
}

fn check_non_negative(what: &'static str, v: &[f32]) -> Result<(), ScoreError> {
    check_finite(what, v, 1)?;
    match v.iter().position(|&x| x < 0.0) {
        None => Ok(()),
        Some(k) => Err(ScoreError::Negative {
            what,
            index: k,
            value: v[k],
        }),
    }
}

/// Volume proxy `exp(Σ log s)` per Gaussian.
pub fn volumes(log_scales: &[f32]) -> Vec<f32> {
    log_scales
        .par_chunks_exact(3)
        .map(|s| ((s[0] as f64 + s[1] as f64 + s[2] as f64).exp()) as f32)
        .collect()
}

/// Linear-interpolated percentile (NumPy's default), `t ∈ [0, 1]`;
/// reorders `v`, which must be non-empty.
pub fn percentile_in_place(v: &mut [f32], t: f64) -> f32 {
    let n = v.len();
    assert!(n > 0, "percentile of an empty set");
    let rank = t.clamp(0.0, 1.0) * (n - 1) as f64;
    let lo = rank.floor() as usize;
    let frac = rank - lo as f64;
    let (_, m, upper) = v.select_nth_unstable_by(lo, f32::total_cmp);
    let a = *m as f64;
    if frac == 0.0 || upper.is_empty() {
        return a as f32;
    }
    let b = upper.iter().copied().fold(f32::INFINITY, f32::min) as f64;
    (a + frac * (b - a)) as f32
}

/// Where a cell's statistics came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StatSource {
    Cell,
    Neighbourhood,
    Global,
}

/// The local statistics of one cell.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CellStats {
    pub theta_local: f32,
    pub max_hits: f32,
    pub source: StatSource,
}

/// Grid-level summary for the report.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GridSummary {
    pub gaussians: usize,
    pub cell_size: f64,
    pub scene_volume: f64,
    pub cells: usize,
    pub cells_own_stats: usize,
    pub cells_neighbourhood_stats: usize,
    pub cells_global_stats: usize,
    pub max_cell_count: usize,
    pub median_cell_count: f64,
    pub global_theta: f32,
}

/// `φ`, `τ` and `w_v` of every Gaussian plus the grid they came from.
#[derive(Clone, Debug)]
pub struct Components {
    pub phi: Vec<f32>,
    pub tau: Vec<f32>,
    pub w_v: Vec<f32>,
    pub summary: GridSummary,
}

/// Computes the three SAGP factors.
pub fn components(inputs: &ScoreInputs, params: &SagpParams) -> Result<Components, ScoreError> {
    inputs.validate()?;
    let n = inputs.len();
    let vol = volumes(inputs.log_scales);
    let grid = CellGrid::build(inputs.means, params.lambda);
    let (global_theta, global_max) = if n > 0 {
        let mut all = vol.clone();
        (
            percentile_in_place(&mut all, params.percentile),
            inputs.hits.iter().copied().fold(0.0f32, f32::max),
        )
    } else {
        (0.0, 0.0)
    };
    let min = params.min_cell_count.max(1);
    let stats: Vec<CellStats> = (0..grid.cells())
        .into_par_iter()
        .map_init(Vec::new, |scratch: &mut Vec<f32>, c| {
            scratch.clear();
            let mut max_hits = 0.0f32;
            let mut gather = |cell: usize, scratch: &mut Vec<f32>| {
                for &i in grid.members(cell) {
                    scratch.push(vol[i as usize]);
                    max_hits = max_hits.max(inputs.hits[i as usize]);
                }
            };
            let source = if grid.count(c) >= min {
                gather(c, scratch);
                StatSource::Cell
            } else {
                for nb in grid.neighbourhood(c) {
                    gather(nb, scratch);
                }
                if scratch.len() >= min {
                    StatSource::Neighbourhood
                } else {
                    StatSource::Global
                }
            };
            if source == StatSource::Global {
                return CellStats {
                    theta_local: global_theta,
                    max_hits: global_max,
                    source,
                };
            }
            CellStats {
                theta_local: percentile_in_place(scratch, params.percentile),
                max_hits,
                source,
            }
        })
        .collect();
    let kappa = params.kappa;
    let (phi, w_v): (Vec<f32>, Vec<f32>) = (0..n)
        .into_par_iter()
        .map(|i| {
            let s = &stats[grid.cell_of[i] as usize];
            let phi = if s.max_hits > 0.0 {
                inputs.hits[i] / s.max_hits
            } else {
                // Nobody around was ever hit: nothing to keep them for.
                0.0
            };
            let w = if s.theta_local > 0.0 {
                ((vol[i] as f64 / s.theta_local as f64).min(1.0)).powf(kappa) as f32
            } else {
                1.0
            };
            (phi, w)
        })
        .unzip();
    let tau: Vec<f32> = inputs
        .opacity_logits
        .par_iter()
        .map(|&a| sigmoid(a))
        .collect();
    let mut counts: Vec<f32> = (0..grid.cells()).map(|c| grid.count(c) as f32).collect();
    let summary = GridSummary {
        gaussians: n,
        cell_size: grid.cell_size,
        scene_volume: grid.scene_volume,
        cells: grid.cells(),
        cells_own_stats: stats
            .iter()
            .filter(|s| s.source == StatSource::Cell)
            .count(),
        cells_neighbourhood_stats: stats
            .iter()
            .filter(|s| s.source == StatSource::Neighbourhood)
            .count(),
        cells_global_stats: stats
            .iter()
            .filter(|s| s.source == StatSource::Global)
            .count(),
        max_cell_count: (0..grid.cells()).map(|c| grid.count(c)).max().unwrap_or(0),
        median_cell_count: if counts.is_empty() {
            0.0
        } else {
            percentile_in_place(&mut counts, 0.5) as f64
        },
        global_theta,
    };
    Ok(Components {
        phi,
        tau,
        w_v,
        summary,
    })
}

/// `S = φ · τ · w_v`.
pub fn sagp_scores(c: &Components) -> Vec<f32> {
    (0..c.phi.len())
        .into_par_iter()
        .map(|i| c.phi[i] * c.tau[i] * c.w_v[i])
        .collect()
}

/// Weights of the linear weighted baseline (paper appendix: best 1.2, 1.0, 0.8).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LwpWeights {
    pub alpha: f32,
    pub beta: f32,
    pub gamma: f32,
}

impl Default for LwpWeights {
    fn default() -> Self {
        LwpWeights {
            alpha: 1.2,
            beta: 1.0,
            gamma: 0.8,
        }
    }
}

/// `α·φ + β·τ + γ·w_v`.
pub fn lwp_scores(c: &Components, w: LwpWeights) -> Vec<f32> {
    (0..c.phi.len())
        .into_par_iter()
        .map(|i| w.alpha * c.phi[i] + w.beta * c.tau[i] + w.gamma * c.w_v[i])
        .collect()
}

/// LightGaussian's global significance `(v / V_ref)^β · Σ(α·T)`, `V_ref`
/// the `ref_percentile` volume (90 %), `significance` the per-Gaussian sum
/// of `α·T` over all training pixels.
pub fn lightgaussian_scores(
    log_scales: &[f32],
    significance: &[f32],
    beta: f64,
    ref_percentile: f64,
) -> Result<Vec<f32>, ScoreError> {
    let n = significance.len();
    check_len("log_scales", log_scales.len(), 3 * n, n)?;
    check_finite("log scale", log_scales, 3)?;
    check_non_negative("significance", significance)?;
    if n == 0 {
        return Ok(Vec::new());
    }
    let vol = volumes(log_scales);
    let mut tmp = vol.clone();
    let v_ref = percentile_in_place(&mut tmp, ref_percentile) as f64;
    Ok((0..n)
        .into_par_iter()
        .map(|i| {
            let ratio = if v_ref > 0.0 {
                vol[i] as f64 / v_ref
            } else {
                1.0
            };
            (ratio.powf(beta) * significance[i] as f64) as f32
        })
        .collect())
}

/// The plain opacity baseline: `τ = sigmoid(a)`.
pub fn opacity_scores(opacity_logits: &[f32]) -> Vec<f32> {
    opacity_logits.par_iter().map(|&a| sigmoid(a)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gaussians::logit;
    use crate::sagp::prune::{PruneRule, keep_mask};

    struct Model {
        means: Vec<f32>,
        log_scales: Vec<f32>,
        logits: Vec<f32>,
        hits: Vec<f32>,
    }

    impl Model {
        fn inputs(&self) -> ScoreInputs<'_> {
            ScoreInputs {
                means: &self.means,
                log_scales: &self.log_scales,
                opacity_logits: &self.logits,
                hits: &self.hits,
            }
        }

        fn push(&mut self, p: [f32; 3], scale: f32, opacity: f32, hits: f32) {
            self.means.extend_from_slice(&p);
            self.log_scales.extend_from_slice(&[scale.ln(); 3]);
            self.logits.push(logit(opacity));
            self.hits.push(hits);
        }

        /// A jittered lattice of equal Gaussians filling `[0, 10)³`.
        fn lattice() -> Model {
            let mut m = Model {
                means: vec![],
                log_scales: vec![],
                logits: vec![],
                hits: vec![],
            };
            for i in 0..1000 {
                let (x, y, z) = (i % 10, (i / 10) % 10, i / 100);
                let j = ((i * 7919) % 13) as f32 / 13.0 * 0.1;
                m.push(
                    [x as f32 + j, y as f32 + 0.5, z as f32 + 0.5],
                    0.1,
                    0.8,
                    100.0,
                );
            }
            m
        }
    }

    #[test]
    fn never_hit_gaussian_is_pruned_first() {
        let mut m = Model::lattice();
        m.hits[437] = 0.0;
        let c = components(&m.inputs(), &SagpParams::default()).unwrap();
        let s = sagp_scores(&c);
        assert_eq!(s[437], 0.0);
        let keep = keep_mask(&s, &m.means, PruneRule::Fraction(0.001));
        assert_eq!(keep.iter().filter(|k| !**k).count(), 1);
        assert!(!keep[437]);
    }

    #[test]
    fn huge_background_gaussian_gains_nothing_from_its_size() {
        // The paper's w_v = min(v/θ_local, 1)^κ caps at 1: a splat 100× the
        // linear size of its peers, with the same opacity and hits, scores
        // exactly like them, while LightGaussian's (v/V_ref)^β keeps growing
        // with volume and ranks it far above them. (w_v lowers only
        // Gaussians *smaller* than θ_local; see the next test.)
        let mut m = Model::lattice();
        m.push([5.2, 5.5, 5.5], 10.0, 0.8, 100.0);
        let n = m.logits.len();
        let c = components(&m.inputs(), &SagpParams::default()).unwrap();
        assert_eq!(c.w_v[n - 1], 1.0);
        let s = sagp_scores(&c);
        assert_eq!(s[n - 1], s[0]);
        let lg = lightgaussian_scores(&m.log_scales, &m.hits, 0.1, 0.9).unwrap();
        // (100³)^0.1 ≈ 3.98
        assert!(
            (lg[n - 1] / lg[0] - 3.98).abs() < 0.01,
            "{} vs {}",
            lg[n - 1],
            lg[0]
        );
    }

    #[test]
    fn order_does_not_change_scores() {
        let mut m = Model::lattice();
        for (i, h) in m.hits.iter_mut().enumerate() {
            *h = ((i * 31) % 97) as f32;
        }
        for (i, l) in m.log_scales.iter_mut().enumerate() {
            *l += ((i * 17) % 11) as f32 * 0.1;
        }
        let c = components(&m.inputs(), &SagpParams::default()).unwrap();
        let s = sagp_scores(&c);
        let n = m.logits.len();
        let perm: Vec<usize> = (0..n).map(|i| (i * 389) % n).collect();
        let p = Model {
            means: perm
                .iter()
                .flat_map(|&i| m.means[3 * i..3 * i + 3].to_vec())
                .collect(),
            log_scales: perm
                .iter()
                .flat_map(|&i| m.log_scales[3 * i..3 * i + 3].to_vec())
                .collect(),
            logits: perm.iter().map(|&i| m.logits[i]).collect(),
            hits: perm.iter().map(|&i| m.hits[i]).collect(),
        };
        let cp = components(&p.inputs(), &SagpParams::default()).unwrap();
        let sp = sagp_scores(&cp);
        for (k, &i) in perm.iter().enumerate() {
            assert_eq!(sp[k], s[i]);
        }
        let keep = keep_mask(&s, &m.means, PruneRule::Fraction(0.6));
        let keep_p = keep_mask(&sp, &p.means, PruneRule::Fraction(0.6));
        for (k, &i) in perm.iter().enumerate() {
            assert_eq!(keep_p[k], keep[i]);
        }
    }

    #[test]
    fn sparse_cells_borrow_neighbourhood_then_global_statistics() {
        let mut m = Model::lattice();
        // A lone one far away: no occupied neighbour cell, global
        // statistics. It stretches the box to ~60³, so ℓ ≈ 7.15 and the
        // lattice fills cells 0 and 1 along x.
        m.push([60.0, 60.0, 60.0], 0.1, 0.8, 1.0);
        // A lone Gaussian in cell 2, beside the lattice's cells, hit once
        // while they are hit 100 times: with its own cell's max it would
        // score φ = 1 and be unprunable.
        m.push([15.0, 5.5, 5.5], 0.1, 0.8, 1.0);
        let n = m.logits.len();
        let c = components(&m.inputs(), &SagpParams::default()).unwrap();
        assert!((c.phi[n - 2] - 0.01).abs() < 1e-6, "{}", c.phi[n - 2]);
        assert!((c.phi[n - 1] - 0.01).abs() < 1e-6, "{}", c.phi[n - 1]);
        assert!(c.summary.cells_global_stats >= 1);
        assert!(c.summary.cells_neighbourhood_stats >= 1);
        // With min_cell_count = 1 every cell uses its own statistics.
        let own = SagpParams {
            min_cell_count: 1,
            ..Default::default()
        };
        let c1 = components(&m.inputs(), &own).unwrap();
        assert_eq!(c1.phi[n - 1], 1.0);
        assert_eq!(c1.summary.cells_own_stats, c1.summary.cells);
    }

    #[test]
    fn small_gaussians_are_scored_by_sqrt_volume_ratio() {
        // Ten Gaussians in one cell, nine with volume 1 and one with 1/64:
        // θ_90 = 1, w = (1/64)^0.5 = 1/8.
        let mut m = Model {
            means: vec![],
            log_scales: vec![],
            logits: vec![],
            hits: vec![],
        };
        for i in 0..10 {
            let s = if i == 3 { 0.25 } else { 1.0 };
            m.push([0.01 * i as f32, 0.0, 0.0], s, 0.5, 10.0);
        }
        let p = SagpParams {
            lambda: 1000.0,
            ..Default::default()
        };
        let c = components(&m.inputs(), &p).unwrap();
        assert_eq!(c.summary.cells, 1);
        assert!((c.w_v[3] - 0.125).abs() < 1e-6, "{}", c.w_v[3]);
        assert_eq!(c.w_v[0], 1.0);
        let s = sagp_scores(&c);
        assert!((s[3] - 0.5 * 0.125).abs() < 1e-6);
        let l = lwp_scores(&c, LwpWeights::default());
        assert!((l[3] - (1.2 + 0.5 + 0.8 * 0.125)).abs() < 1e-6);
        assert_eq!(opacity_scores(&m.logits)[3], 0.5);
    }

    #[test]
    fn bad_buffers_are_reported_by_index() {
        let mut m = Model::lattice();
        m.hits[5] = -1.0;
        let e = components(&m.inputs(), &SagpParams::default()).unwrap_err();
        assert_eq!(
            e,
            ScoreError::Negative {
                what: "hit count",
                index: 5,
                value: -1.0
            }
        );
        m.hits.pop();
        let e = components(&m.inputs(), &SagpParams::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("hits has 999 values, expected 1000"), "{e}");
        m.hits.push(1.0);
        m.hits[5] = 1.0;
        m.means[7] = f32::NAN;
        let e = components(&m.inputs(), &SagpParams::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("Gaussian 2: mean"), "{e}");
    }

    #[test]
    fn percentile_matches_numpy_linear() {
        let mut v = [1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0];
        // np.percentile(1..=10, 90) = 9.1
        assert!((percentile_in_place(&mut v, 0.9) - 9.1).abs() < 1e-5);
        assert_eq!(percentile_in_place(&mut [3.0], 0.9), 3.0);
    }
}
