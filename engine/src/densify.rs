//! Adaptive density control as in 3DGS (Kerbl et al. 2023, §5.2) and the
//! mechanics of pruning: every change to the set of Gaussians goes through
//! here so the model, its Adam state and the densification statistics stay
//! aligned.
//!
//! * Statistics: per Gaussian, the sum over views where it was visible of
//!   the norm of its screen-space mean gradient in NDC units (3DGS's
//!   threshold 2e-4 is defined on those), the number of such views, and the
//!   largest screen radius.
//! * Densify: Gaussians whose mean gradient reaches the threshold are cloned
//!   when small (largest scale ≤ `percent_dense · extent`) or split into two
//!   samples drawn from themselves, with scales divided by `0.8·N`, when
//!   large. A hard cap bounds the model size: when the candidates would
//!   exceed it, the ones with the largest gradients win. Background (sky)
//!   Gaussians are never densified: the seeded sky already covers every
//!   view at its design resolution, so densifying it would only grow the sky
//!   at the expense of the scene (and size SAGP's cells from the sky
//!   sphere).
//! * Budget (optional, ours): with `densify_budget` set, each step grows
//!   the model by an even share of the room left below the budget
//!   ([`budget_cap`]), taking the largest gradients whether or not they
//!   reach the threshold ([`DensifyConfig::for_step`]).
//! * Prune: opacity below `min_opacity`, and (after the first opacity reset,
//!   or where 3DGS's first reset falls scaled to the run length: see
//!   [`SizePruneStart`]) Gaussians larger than `max_screen_size` pixels on
//!   screen or than `big_world_fraction · extent` in the world — except
//!   background (sky) Gaussians beyond [`DensifyConfig::background`].
//! * Opacity reset: opacities are clamped to at most 0.01 and their Adam
//!   moments forgotten.
//! * Pruning hooks: [`PruneSchedule`] turns fractions of training into
//!   iterations; a [`PruneScorer`] decides which Gaussians go (SAGP plugs in
//!   here; [`OpacityPruner`] is the fallback), and [`remove`] applies it.

use glam::{Quat, Vec3};
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::gaussians::{Gaussians, logit, sigmoid};
use crate::optim::Adam;

/// Thresholds of adaptive density control (3DGS defaults).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, clap::Args)]
pub struct DensifyConfig {
    /// Mean screen-space gradient norm that triggers densification
    #[arg(
        long = "densify-grad-threshold",
        id = "densify_grad_threshold",
        default_value_t = 2e-4
    )]
    #[serde(rename = "densify_grad_threshold")]
    pub grad_threshold: f32,
    /// Clone/split boundary, as a fraction of the scene extent
    #[arg(long, default_value_t = 0.01)]
    pub percent_dense: f32,
    /// Gaussians with a lower opacity are pruned
    #[arg(long, default_value_t = 0.005)]
    pub min_opacity: f32,
    /// Screen radius in pixels above which a Gaussian is pruned (once size pruning has started)
    #[arg(long, default_value_t = 20.0)]
    pub max_screen_size: f32,
    /// World size, as a fraction of the extent, above which a Gaussian is pruned (same condition)
    #[arg(long, default_value_t = 0.1)]
    pub big_world_fraction: f32,
    /// Samples a split Gaussian becomes
    #[arg(long, default_value_t = 2)]
    pub split_samples: usize,
    /// Hard cap on the number of Gaussians (memory budget)
    #[arg(long, default_value_t = 5_000_000)]
    pub max_gaussians: usize,
    /// Number of Gaussians densification grows the model to, in even
    /// shares over its steps, largest gradients first whatever the
    /// threshold (0 = no target: the threshold decides)
    #[arg(long = "densify-budget", id = "densify_budget", default_value_t = 0)]
    #[serde(rename = "densify_budget", default)]
    pub budget: usize,
    /// Gaussians beyond this sphere are background (the sky): they are never
    /// pruned for their size (they are huge in world units by design) and
    /// never cloned or split. Set from the scene at run time, so not a
    /// parameter; checkpoints record it beside the configuration.
    #[arg(skip)]
    #[serde(skip)]
    pub background: Option<BackgroundSphere>,
}

impl Default for DensifyConfig {
    fn default() -> DensifyConfig {
        crate::config::defaults()
    }
}

impl DensifyConfig {
    /// The configuration of one densification step of a model of `n`
    /// Gaussians with `steps_left` steps to go (this one included). With a
    /// budget the step grows the model to [`budget_cap`] (never past
    /// `max_gaussians`): every Gaussian with a gradient is a candidate,
    /// largest first, so growth follows the budget even after the
    /// gradients have fallen below the threshold — 3DGS's growth is front-
    /// loaded, and with the threshold kept an even share of the room is
    /// not reached by the later steps. Without a budget, `self`.
    pub fn for_step(&self, n: usize, steps_left: u64) -> DensifyConfig {
        if self.budget == 0 {
            return *self;
        }
        DensifyConfig {
            max_gaussians: self
                .max_gaussians
                .min(budget_cap(self.budget, n, steps_left)),
            grad_threshold: f32::MIN_POSITIVE,
            ..*self
        }
    }
}

/// The region beyond which Gaussians are background (see
/// [`DensifyConfig::background`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct BackgroundSphere {
    pub centre: [f32; 3],
    pub radius: f32,
}

impl BackgroundSphere {
    pub fn contains_background(&self, mean: [f32; 3]) -> bool {
        let d = Vec3::from_array(mean) - Vec3::from_array(self.centre);
        d.length() > self.radius
    }
}

/// When density control starts pruning Gaussians for their size. 3DGS
/// starts at its first opacity reset (iteration 3000 of 30k), so the large
/// initial Gaussians get the chance to shrink first.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SizePruneStart {
    /// After the first opacity reset of this run. Its interval is floored
    /// (`opacity_reset_min_interval`), so a run that densifies for less than
    /// the floor (every refinement of ≤ 2000 iterations at the default
    /// floor) never prunes for size.
    #[default]
    Reset,
    /// Where 3DGS's first reset falls, scaled to the run length but not
    /// floored (ours: 300 of 3000 iterations, 150 of 1500).
    Scaled,
}

crate::named_enum!(SizePruneStart, "size-pruning start", {
    Reset => "reset",
    Scaled => "scaled",
});

/// When densification happens, in iterations. 3DGS's schedule for 30k
/// iterations (every 100 from 500 to 15k, opacity reset every 3000) is
/// scaled to the run length by [`DensifySchedule::scaled`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct DensifySchedule {
    pub from: u64,
    pub until: u64,
    pub interval: u64,
    pub opacity_reset_interval: u64,
    /// Oversized Gaussians are pruned after this iteration.
    pub prune_big_after: u64,
}

/// The reference run length of 3DGS's schedule.
pub const REFERENCE_ITERATIONS: u64 = 30_000;

impl DensifySchedule {
    /// 3DGS's schedule scaled by `s = total / 30000`, so a run of any length
    /// densifies over its first half with the reference's number of opacity
    /// resets — but the interval never drops below `min_interval` (each step
    /// must average gradients over several views) and the reset interval
    /// never below `min_reset_interval` (opacities need some hundreds of
    /// iterations to recover from a reset; a short run that cannot afford
    /// that gets no reset, like OpenSplat at 2000 iterations). Size pruning
    /// starts as `size_prune` says.
    pub fn scaled(
        total: u64,
        min_interval: u64,
        min_reset_interval: u64,
        size_prune: SizePruneStart,
    ) -> DensifySchedule {
        let s = |it: u64| ((it as f64) * total as f64 / REFERENCE_ITERATIONS as f64).round() as u64;
        let opacity_reset_interval = s(3000).max(min_reset_interval).max(1);
        DensifySchedule {
            from: s(500),
            until: s(15_000),
            interval: s(100).max(min_interval).max(1),
            opacity_reset_interval,
            prune_big_after: match size_prune {
                SizePruneStart::Reset => opacity_reset_interval,
                SizePruneStart::Scaled => s(3000),
            },
        }
    }

    /// Whether to densify after iteration `it` (1-based, as 3DGS counts).
    pub fn densify_at(&self, it: u64) -> bool {
        it > self.from && it < self.until && it.is_multiple_of(self.interval)
    }

    /// Whether to reset opacities after iteration `it` (1-based).
    pub fn reset_at(&self, it: u64) -> bool {
        it > 0 && it < self.until && it.is_multiple_of(self.opacity_reset_interval)
    }

    /// Whether statistics are gathered at iteration `it` (1-based).
    pub fn gathering(&self, it: u64) -> bool {
        it < self.until
    }

    /// Whether oversized Gaussians are pruned at `it`.
    pub fn prune_big(&self, it: u64) -> bool {
        it > self.prune_big_after
    }

    /// Densification steps at iteration `it` or later.
    pub fn steps_from(&self, it: u64) -> u64 {
        let interval = self.interval.max(1);
        let first = it.max(self.from + 1);
        let Some(last) = self.until.checked_sub(1).filter(|&l| l >= first) else {
            return 0;
        };
        last / interval - (first - 1) / interval
    }
}

/// The model size a densification step may reach when densification aims
/// at `budget` Gaussians and `steps_left` steps (this one included) remain:
/// the room left is shared evenly among them, so the model reaches the
/// budget at the last step when there are candidates enough, and room that
/// pruning frees is spent by the later steps. A model at or above the
/// budget does not grow. Ours: Taming 3DGS and 3DGS-MCMC also grow to a
/// budget, with their own schedules and candidate scores; this one ranks
/// candidates by 3DGS's mean gradient, as the hard cap does.
pub fn budget_cap(budget: usize, n: usize, steps_left: u64) -> usize {
    let room = budget.saturating_sub(n);
    let steps = usize::try_from(steps_left.max(1)).unwrap_or(usize::MAX);
    n + room.div_ceil(steps)
}

/// Per-Gaussian statistics accumulated between densification steps.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DensifyStats {
    pub grad_accum: Vec<f32>,
    pub denom: Vec<u32>,
    pub max_radii: Vec<f32>,
}

impl DensifyStats {
    pub fn new(n: usize) -> DensifyStats {
        DensifyStats {
            grad_accum: vec![0.0; n],
            denom: vec![0; n],
            max_radii: vec![0.0; n],
        }
    }

    pub fn len(&self) -> usize {
        self.denom.len()
    }

    pub fn is_empty(&self) -> bool {
        self.denom.is_empty()
    }

    /// Adds one view: `means2d_grad` is `∂L/∂mean2d` in pixels (`2N`),
    /// `radii` the screen radii (0 = not visible) of a `width × height`
    /// render. The gradient is converted to NDC (`× (W/2, H/2)`) because
    /// 3DGS's threshold is defined there.
    pub fn add_view(&mut self, means2d_grad: &[f32], radii: &[f32], width: u32, height: u32) {
        assert_eq!(radii.len(), self.len(), "radii size");
        assert_eq!(means2d_grad.len(), 2 * self.len(), "means2d gradient size");
        let (sx, sy) = (0.5 * width as f32, 0.5 * height as f32);
        for i in 0..self.len() {
            if radii[i] > 0.0 {
                let gx = means2d_grad[2 * i] * sx;
                let gy = means2d_grad[2 * i + 1] * sy;
                self.grad_accum[i] += (gx * gx + gy * gy).sqrt();
                self.denom[i] += 1;
                self.max_radii[i] = self.max_radii[i].max(radii[i]);
            }
        }
    }

    /// Mean gradient norm per Gaussian (0 where it was never visible).
    pub fn mean_grads(&self) -> Vec<f32> {
        self.grad_accum
            .iter()
            .zip(&self.denom)
            .map(|(&g, &d)| if d > 0 { g / d as f32 } else { 0.0 })
            .collect()
    }

    fn retain(&mut self, keep: &[bool]) {
        let mut it = keep.iter();
        self.grad_accum.retain(|_| *it.next().unwrap());
        let mut it = keep.iter();
        self.denom.retain(|_| *it.next().unwrap());
        let mut it = keep.iter();
        self.max_radii.retain(|_| *it.next().unwrap());
    }

    fn reset(&mut self, n: usize) {
        *self = DensifyStats::new(n);
    }
}

/// What one densification step did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct DensifyReport {
    pub cloned: usize,
    pub split: usize,
    pub pruned: usize,
    /// Candidates dropped because of the hard cap.
    pub capped: usize,
}

/// Removes the Gaussians whose `keep` flag is false from the model, its
/// optimiser state and the statistics (and from `frozen`, when given).
pub fn remove(
    model: &mut Gaussians,
    adam: &mut Adam,
    stats: &mut DensifyStats,
    frozen: Option<&mut Vec<bool>>,
    keep: &[bool],
) -> usize {
    let removed = keep.iter().filter(|k| !**k).count();
    if removed == 0 {
        return 0;
    }
    model.retain(keep);
    adam.retain(keep);
    stats.retain(keep);
    if let Some(f) = frozen {
        let mut it = keep.iter();
        f.retain(|_| *it.next().unwrap());
    }
    removed
}

/// Appends `new` Gaussians with fresh optimiser state and statistics.
fn append(
    model: &mut Gaussians,
    adam: &mut Adam,
    stats: &mut DensifyStats,
    frozen: Option<&mut Vec<bool>>,
    new: &Gaussians,
) {
    model.extend(new);
    adam.append_zeros(new.len());
    let n = model.len();
    stats.grad_accum.resize(n, 0.0);
    stats.denom.resize(n, 0);
    stats.max_radii.resize(n, 0.0);
    if let Some(f) = frozen {
        f.resize(n, false);
    }
}

/// One 3DGS densify-and-prune step. Frozen Gaussians (when `frozen` is
/// given) are never cloned, split or pruned. Statistics are reset afterwards.
#[allow(clippy::too_many_arguments)]
pub fn densify_and_prune<R: Rng>(
    model: &mut Gaussians,
    adam: &mut Adam,
    stats: &mut DensifyStats,
    mut frozen: Option<&mut Vec<bool>>,
    cfg: &DensifyConfig,
    extent: f32,
    prune_big: bool,
    rng: &mut R,
) -> DensifyReport {
    let n = model.len();
    assert_eq!(
        stats.len(),
        n,
        "densification statistics do not match the model"
    );
    let grads = stats.mean_grads();
    let is_frozen = |f: &Option<&mut Vec<bool>>, i: usize| f.as_ref().is_some_and(|f| f[i]);
    let is_background = |model: &Gaussians, i: usize| {
        cfg.background
            .is_some_and(|b| b.contains_background(model.mean(i)))
    };
    let boundary = cfg.percent_dense * extent;

    // Candidates, largest gradient first (index breaks ties: deterministic).
    let mut candidates: Vec<usize> = (0..n)
        .filter(|&i| {
            grads[i] >= cfg.grad_threshold && !is_frozen(&frozen, i) && !is_background(model, i)
        })
        .collect();
    candidates.sort_by(|&a, &b| grads[b].total_cmp(&grads[a]).then(a.cmp(&b)));
    let samples = cfg.split_samples.max(1);
    let mut budget = cfg.max_gaussians.saturating_sub(n);
    let (mut clones, mut splits) = (Vec::new(), Vec::new());
    let mut capped = 0;
    for i in candidates {
        let small = max_scale(model, i) <= boundary;
        let cost = if small { 1 } else { samples - 1 };
        if cost > budget {
            capped += 1;
            continue;
        }
        budget -= cost;
        if small {
            clones.push(i);
        } else {
            splits.push(i);
        }
    }
    clones.sort_unstable();
    splits.sort_unstable();

    let mut new = model.select(&clones);
    for &i in &splits {
        let q = &model.quats[4 * i..4 * i + 4];
        let rot = Quat::from_xyzw(q[1], q[2], q[3], q[0]).normalize();
        let s = Vec3::from_array(model.scale(i));
        let mean = Vec3::from_array(model.mean(i));
        let k3 = model.coeffs() * 3;
        let sh = model.sh[i * k3..(i + 1) * k3].to_vec();
        let ls = (s / (0.8 * samples as f32)).to_array().map(f32::ln);
        for _ in 0..samples {
            let offset = Vec3::new(normal(rng), normal(rng), normal(rng)) * s;
            let p = mean + rot * offset;
            new.push(
                p.to_array(),
                ls,
                [q[0], q[1], q[2], q[3]],
                model.opacity_logits[i],
                &sh,
            );
        }
    }
    append(model, adam, stats, frozen.as_deref_mut(), &new);

    // Remove the split originals, then prune.
    let mut keep = vec![true; model.len()];
    for &i in &splits {
        keep[i] = false;
    }
    let mut pruned = 0;
    for (i, k) in keep.iter_mut().enumerate() {
        if !*k || is_frozen(&frozen, i) {
            continue;
        }
        let big = prune_big
            && !is_background(model, i)
            && (stats.max_radii[i] > cfg.max_screen_size
                || max_scale(model, i) > cfg.big_world_fraction * extent);
        if model.opacity(i) < cfg.min_opacity || big {
            *k = false;
            pruned += 1;
        }
    }
    remove(model, adam, stats, frozen, &keep);
    stats.reset(model.len());
    DensifyReport {
        cloned: clones.len(),
        split: splits.len(),
        pruned,
        capped,
    }
}

fn max_scale(model: &Gaussians, i: usize) -> f32 {
    let s = model.scale(i);
    s[0].max(s[1]).max(s[2])
}

/// A standard normal sample (Box–Muller; `rand` alone has no normal
/// distribution and one formula is not worth a dependency). Split samples
/// draw three per sample, sources in index order: a device engine that
/// draws them the same way splits exactly as this module does.
pub fn normal<R: Rng>(rng: &mut R) -> f32 {
    let u1: f64 = 1.0 - rng.random::<f64>(); // (0, 1]
    let u2: f64 = rng.random::<f64>();
    ((-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()) as f32
}

/// Clamps every (non-frozen) opacity to at most `max_opacity` (3DGS: 0.01)
/// and forgets the opacity moments.
pub fn reset_opacity(
    model: &mut Gaussians,
    adam: &mut Adam,
    frozen: Option<&[bool]>,
    max_opacity: f32,
) {
    let cap = logit(max_opacity);
    for (i, o) in model.opacity_logits.iter_mut().enumerate() {
        if frozen.is_some_and(|f| f[i]) {
            continue;
        }
        if sigmoid(*o) > max_opacity {
            *o = cap;
        }
    }
    adam.reset_opacity();
}

/// Pruning at fixed fractions of training (the paper prunes at 7k, 15k and
/// 25k of 30k iterations during block refinement). Written as the
/// comma-separated fractions (`0.2333,0.5,0.8333`; empty: never), in
/// parameters and JSON alike.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PruneSchedule {
    pub fractions: Vec<f64>,
}

impl std::str::FromStr for PruneSchedule {
    type Err = String;
    fn from_str(s: &str) -> Result<PruneSchedule, String> {
        let fractions = s
            .split(',')
            .map(str::trim)
            .filter(|t| !t.is_empty())
            .map(|t| match t.parse::<f64>() {
                Ok(f) if (0.0..=1.0).contains(&f) => Ok(f),
                _ => Err(format!(
                    "prune_at: '{t}' is not a fraction of training in [0, 1]"
                )),
            })
            .collect::<Result<_, _>>()?;
        Ok(PruneSchedule { fractions })
    }
}

impl std::fmt::Display for PruneSchedule {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let parts: Vec<String> = self.fractions.iter().map(f64::to_string).collect();
        f.write_str(&parts.join(","))
    }
}

impl Serialize for PruneSchedule {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&self.to_string())
    }
}

impl<'de> Deserialize<'de> for PruneSchedule {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<PruneSchedule, D::Error> {
        String::deserialize(d)?
            .parse()
            .map_err(serde::de::Error::custom)
    }
}

impl PruneSchedule {
    /// The paper's 7k/15k/25k of 30k.
    pub fn paper() -> PruneSchedule {
        PruneSchedule {
            fractions: vec![7.0 / 30.0, 15.0 / 30.0, 25.0 / 30.0],
        }
    }

    /// The (1-based) iterations of a `total`-iteration run at which to prune;
    /// fractions outside `(0, 1]` are ignored.
    pub fn iterations(&self, total: u64) -> Vec<u64> {
        let mut its: Vec<u64> = self
            .fractions
            .iter()
            .filter(|f| **f > 0.0 && **f <= 1.0)
            .map(|f| ((f * total as f64).round() as u64).max(1))
            .collect();
        its.sort_unstable();
        its.dedup();
        its
    }
}

/// Per-Gaussian visibility gathered over training views, what importance
/// scorers (SAGP's ray-intersection frequency, LightGaussian's
/// significance) read.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Visibility {
    /// Pixels where the Gaussian was blended, summed over views.
    pub hits: Vec<u64>,
    /// `Σ αᵢTᵢ` over pixels and views.
    pub significance: Vec<f64>,
}

/// Decides which Gaussians a pruning hook removes.
pub trait PruneScorer {
    /// A short name for logs and `train_stats.json`.
    fn name(&self) -> &str;
    /// `keep[i]` for every Gaussian of `model`.
    fn keep(&mut self, model: &Gaussians, visibility: &Visibility) -> Vec<bool>;
}

/// The fallback scorer: removes the `ratio` least opaque Gaussians (and any
/// never seen by a training view).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct OpacityPruner {
    pub ratio: f64,
}

impl PruneScorer for OpacityPruner {
    fn name(&self) -> &str {
        "opacity"
    }

    fn keep(&mut self, model: &Gaussians, visibility: &Visibility) -> Vec<bool> {
        let n = model.len();
        let seen = |i: usize| visibility.hits.get(i).is_none_or(|&h| h > 0);
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&a, &b| {
            model.opacity_logits[a]
                .total_cmp(&model.opacity_logits[b])
                .then(a.cmp(&b))
        });
        let drop = ((self.ratio.clamp(0.0, 1.0) * n as f64).floor() as usize).min(n);
        let mut keep: Vec<bool> = (0..n).map(seen).collect();
        for &i in &order[..drop] {
            keep[i] = false;
        }
        keep
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::optim::AdamConfig;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// Gaussian `i` at x = i with scale `scales[i]`, opacity 0.5.
    fn model(scales: &[f32]) -> Gaussians {
        let mut g = Gaussians::empty(0);
        for (i, &s) in scales.iter().enumerate() {
            g.push(
                [i as f32, 0.0, 0.0],
                [s.ln(), (s * 0.5).ln(), (s * 0.1).ln()],
                [1.0, 0.0, 0.0, 0.0],
                0.0,
                &[i as f32, 0.0, 0.0],
            );
        }
        g
    }

    #[test]
    fn schedule_scales_with_the_run_length() {
        let full = DensifySchedule::scaled(30_000, 1, 1, SizePruneStart::Reset);
        assert_eq!(
            full,
            DensifySchedule {
                from: 500,
                until: 15_000,
                interval: 100,
                opacity_reset_interval: 3000,
                prune_big_after: 3000,
            }
        );
        let short = DensifySchedule::scaled(3000, 20, 300, SizePruneStart::Reset);
        let got = (
            short.from,
            short.until,
            short.interval,
            short.opacity_reset_interval,
        );
        assert_eq!(got, (50, 1500, 20, 300));
        assert!(short.densify_at(60) && !short.densify_at(50) && !short.densify_at(1500));
        assert!(short.reset_at(300) && !short.reset_at(1800));
        // With the floors, a 2000-iteration run densifies every 100 and
        // never resets (its reset interval exceeds its densification window).
        let s2k = DensifySchedule::scaled(2000, 100, 1000, SizePruneStart::Reset);
        assert_eq!((s2k.from, s2k.until, s2k.interval), (33, 1000, 100));
        assert!((0..=2000).all(|it| !s2k.reset_at(it)));
        let size_pruning = |s: DensifySchedule| -> Vec<u64> {
            (0..=2000)
                .filter(|&it| s.densify_at(it) && s.prune_big(it))
                .collect()
        };
        // … so it never prunes for size, unless the start is scaled: then
        // at its densification steps after 200 (3DGS's 3000, scaled).
        assert!(size_pruning(s2k).is_empty());
        let scaled = DensifySchedule::scaled(2000, 100, 1000, SizePruneStart::Scaled);
        assert_eq!(
            size_pruning(scaled),
            (300..1000).step_by(100).collect::<Vec<_>>()
        );
        assert_eq!(scaled.opacity_reset_interval, s2k.opacity_reset_interval);
    }

    #[test]
    fn steps_from_counts_the_densification_steps_left() {
        let s2k = DensifySchedule::scaled(2000, 100, 1000, SizePruneStart::Reset);
        let steps: Vec<u64> = (0..=2000).filter(|&it| s2k.densify_at(it)).collect();
        for it in 0..=2000 {
            let want = steps.iter().filter(|&&s| s >= it).count() as u64;
            assert_eq!(s2k.steps_from(it), want, "iteration {it}");
        }
        assert_eq!(s2k.steps_from(100), 9);
        let none = DensifySchedule { until: 0, ..s2k };
        assert_eq!(none.steps_from(0), 0);
    }

    #[test]
    fn the_budget_is_shared_evenly_among_the_steps_left() {
        // 9 steps to grow 1000 Gaussians by 9000: 1000 per step.
        assert_eq!(budget_cap(10_000, 1000, 9), 2000);
        // The last step may take all the room; a remainder rounds up.
        assert_eq!(budget_cap(10_000, 9000, 1), 10_000);
        assert_eq!(budget_cap(10, 3, 2), 7);
        // At or above the budget the model does not grow; no steps left
        // counts as one.
        assert_eq!(budget_cap(10_000, 12_000, 3), 12_000);
        assert_eq!(budget_cap(10_000, 9000, 0), 10_000);
        // Steps that grow by their cap reach the budget exactly.
        let s = DensifySchedule::scaled(2000, 100, 1000, SizePruneStart::Reset);
        let mut n = 11_384;
        for it in (0..=2000).filter(|&it| s.densify_at(it)) {
            n = budget_cap(45_000, n, s.steps_from(it));
        }
        assert_eq!(n, 45_000);
        // The step's configuration: unchanged without a budget; with one,
        // the share as the cap and every gradient a candidate.
        let free = DensifyConfig::default();
        assert_eq!(free.for_step(1000, 9), free);
        let budgeted = DensifyConfig {
            budget: 10_000,
            ..free
        };
        let step = budgeted.for_step(1000, 9);
        assert_eq!(step.max_gaussians, 2000);
        assert!(step.grad_threshold > 0.0 && step.grad_threshold < 1e-30);
        let tight = DensifyConfig {
            max_gaussians: 1500,
            ..budgeted
        };
        assert_eq!(tight.for_step(1000, 9).max_gaussians, 1500);
    }

    #[test]
    fn gradients_are_converted_to_ndc_and_averaged_over_visible_views() {
        let mut s = DensifyStats::new(2);
        s.add_view(&[3e-6, 4e-6, 1.0, 1.0], &[2.0, 0.0], 200, 100);
        s.add_view(&[0.0, 0.0, 1.0, 1.0], &[5.0, 0.0], 200, 100);
        // |(3e-6·100, 4e-6·50)| = |(3e-4, 2e-4)|, averaged with 0.
        let want = (3e-4f32.powi(2) + 2e-4f32.powi(2)).sqrt() / 2.0;
        let m = s.mean_grads();
        assert!((m[0] - want).abs() < 1e-9);
        assert_eq!(m[1], 0.0);
        assert_eq!(s.max_radii, vec![5.0, 0.0]);
    }

    #[test]
    fn clones_small_splits_large_prunes_transparent_and_keeps_state_aligned() {
        // extent 10 → boundary 0.1: Gaussian 0 is small, 1 large, 2 has no
        // gradient, 3 is transparent.
        let mut g = model(&[0.05, 0.5, 0.05, 0.05]);
        g.opacity_logits[3] = logit(0.001);
        let mut adam = Adam::new(AdamConfig::default(), &g);
        adam.means.m = (0..12).map(|i| i as f32).collect();
        let mut stats = DensifyStats::new(4);
        stats.grad_accum = vec![1e-3, 1e-3, 0.0, 0.0];
        stats.denom = vec![1, 1, 1, 1];
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let r = densify_and_prune(
            &mut g,
            &mut adam,
            &mut stats,
            None,
            &DensifyConfig::default(),
            10.0,
            false,
            &mut rng,
        );
        assert_eq!((r.cloned, r.split, r.pruned, r.capped), (1, 1, 1, 0));
        // 4 + 1 clone + 2 samples − 1 split original − 1 pruned = 5.
        assert_eq!(g.len(), 5);
        assert_eq!(adam.len(), 5);
        assert_eq!(stats.len(), 5);
        assert!(g.validate().is_ok());
        // Survivors keep their moments; new ones start at zero.
        assert_eq!(&adam.means.m[0..3], &[0.0, 1.0, 2.0]);
        assert_eq!(&adam.means.m[3..6], &[6.0, 7.0, 8.0]);
        assert!(adam.means.m[6..].iter().all(|&m| m == 0.0));
        // The clone duplicates Gaussian 0; the split samples are smaller by
        // 1/(0.8·2) and lie near Gaussian 1.
        assert_eq!(g.mean(2), [0.0, 0.0, 0.0]);
        for i in 3..5 {
            assert!((g.scale(i)[0] - 0.5 / 1.6).abs() < 1e-5);
            assert!((g.mean(i)[0] - 1.0).abs() < 2.0);
        }
        assert!(
            stats.grad_accum.iter().all(|&x| x == 0.0),
            "statistics reset"
        );
    }

    #[test]
    fn hard_cap_keeps_the_largest_gradients_and_frozen_are_untouched() {
        let mut g = model(&[0.05, 0.05, 0.05, 0.05]);
        let mut adam = Adam::new(AdamConfig::default(), &g);
        let mut stats = DensifyStats::new(4);
        stats.grad_accum = vec![1e-3, 3e-3, 2e-3, 5e-3];
        stats.denom = vec![1; 4];
        let mut frozen = vec![false, false, false, true];
        let cfg = DensifyConfig {
            max_gaussians: 6,
            ..DensifyConfig::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let r = densify_and_prune(
            &mut g,
            &mut adam,
            &mut stats,
            Some(&mut frozen),
            &cfg,
            10.0,
            false,
            &mut rng,
        );
        assert_eq!((r.cloned, r.capped), (2, 1));
        assert_eq!(g.len(), 6);
        // Gaussians 1 and 2 (largest unfrozen gradients) were cloned.
        assert_eq!(g.mean(4), [1.0, 0.0, 0.0]);
        assert_eq!(g.mean(5), [2.0, 0.0, 0.0]);
        assert_eq!(frozen, vec![false, false, false, true, false, false]);
    }

    #[test]
    fn big_gaussians_are_pruned_only_when_asked() {
        let mut g = model(&[0.05, 2.0]);
        let mut adam = Adam::new(AdamConfig::default(), &g);
        let mut stats = DensifyStats::new(2);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let cfg = DensifyConfig::default();
        densify_and_prune(
            &mut g, &mut adam, &mut stats, None, &cfg, 10.0, false, &mut rng,
        );
        assert_eq!(g.len(), 2);
        let mut stats = DensifyStats::new(2);
        stats.max_radii = vec![30.0, 0.0];
        let r = densify_and_prune(
            &mut g, &mut adam, &mut stats, None, &cfg, 10.0, true, &mut rng,
        );
        assert_eq!((r.pruned, g.len()), (2, 0));
    }

    #[test]
    fn background_gaussians_are_neither_densified_nor_pruned_for_size() {
        // Gaussians 0 and 1 lie inside a sphere of radius 1.5 around the
        // origin, 2 and 3 beyond it (the sky); all have large gradients and
        // screen radii, 1 and 3 are large in the world.
        let mut g = model(&[0.05, 2.0, 0.05, 2.0]);
        let mut adam = Adam::new(AdamConfig::default(), &g);
        let mut stats = DensifyStats::new(4);
        stats.grad_accum = vec![1e-3; 4];
        stats.denom = vec![1; 4];
        let cfg = DensifyConfig {
            max_screen_size: 1e9,
            background: Some(BackgroundSphere {
                centre: [0.0; 3],
                radius: 1.5,
            }),
            ..DensifyConfig::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let r = densify_and_prune(
            &mut g, &mut adam, &mut stats, None, &cfg, 10.0, true, &mut rng,
        );
        // Scene: 0 cloned, 1 split (and its samples, too big, pruned with
        // it); sky: untouched.
        assert_eq!((r.cloned, r.split), (1, 1));
        let xs: Vec<f32> = (0..g.len()).map(|i| g.mean(i)[0]).collect();
        assert_eq!(xs.iter().filter(|&&x| x == 2.0).count(), 1, "{xs:?}");
        assert_eq!(xs.iter().filter(|&&x| x == 3.0).count(), 1, "{xs:?}");
        assert_eq!(xs.iter().filter(|&&x| x == 0.0).count(), 2, "{xs:?}");
    }

    #[test]
    fn opacity_reset_clamps_and_forgets_moments() {
        let mut g = model(&[0.1, 0.1]);
        g.opacity_logits = vec![logit(0.9), logit(0.001)];
        let mut adam = Adam::new(AdamConfig::default(), &g);
        adam.opacity_logits.m = vec![1.0, 1.0];
        reset_opacity(&mut g, &mut adam, None, 0.01);
        assert!((g.opacity(0) - 0.01).abs() < 1e-6);
        assert!((g.opacity(1) - 0.001).abs() < 1e-6);
        assert_eq!(adam.opacity_logits.m, vec![0.0, 0.0]);
    }

    #[test]
    fn prune_schedule_and_opacity_fallback() {
        assert_eq!(
            PruneSchedule::paper().iterations(30_000),
            vec![7000, 15_000, 25_000]
        );
        assert_eq!(
            PruneSchedule {
                fractions: vec![0.5, 0.5, 0.0, 2.0]
            }
            .iterations(10),
            vec![5]
        );
        let mut g = model(&[0.1, 0.1, 0.1, 0.1]);
        g.opacity_logits = vec![0.3, -1.0, 2.0, 0.0];
        let vis = Visibility {
            hits: vec![1, 1, 0, 1],
            significance: vec![0.0; 4],
        };
        let keep = OpacityPruner { ratio: 0.25 }.keep(&g, &vis);
        assert_eq!(keep, vec![true, false, false, true]);
        let mut adam = Adam::new(AdamConfig::default(), &g);
        let mut stats = DensifyStats::new(4);
        assert_eq!(remove(&mut g, &mut adam, &mut stats, None, &keep), 2);
        assert_eq!((g.len(), adam.len(), stats.len()), (2, 2, 2));
    }
}
