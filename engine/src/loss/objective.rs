//! The total training objective (paper eq. 12 plus the flattening term):
//! `L = (1−λ)·L1 + λ·(1−SSIM) + λ1·L_n + λ2·L_dn + λ3·(w_d·L_id) + λs·L_s`,
//! with the gradients the rasteriser's backward pass consumes (`w_d = 1` and
//! `L_id` relative by default: `super::inverse_depth`).
//!
//! Which terms run is decided here, in one place, so a log line can say
//! exactly what was optimised ([`ActiveTerms`]):
//! * a weight of 0 disables its term (the ablation switches);
//! * the geometry terms (`L_n`, `L_dn`, `L_id`) run only once the trainer
//!   says geometry is on (`geometry = true`, from a configurable iteration);
//! * without a normal prior `L_n` is off and `L_dn` is *self-supervised*: its
//!   target is the rendered normal with the gradient stopped, i.e. the
//!   depth–normal consistency of the model with itself;
//! * without a depth prior `L_id` is off.
//!
//! Geometry terms only see pixels that are inside the caller's mask, have a
//! rendered coverage of at least `min_alpha` (depth is meaningless where
//! nothing was hit), and are not sky according to the depth prior (inverse
//! depth ≤ 0 or not finite). The photometric term sees every pixel.

use super::dnormal::dnormal_loss;
use super::flatten::flatten_loss;
use super::inverse_depth::{Confidence, InvDepthUnits, inverse_depth_loss, prior_is_valid};
use super::l1::l1_with_grad;
use super::normal::normal_prior_loss;
use super::ssim::{SsimConvention, SsimError, ssim_with_grad};
use crate::camera::Intrinsics;
use crate::image::ImageF32;

/// Weights and constants of the objective. A weight of 0 disables its term.
/// The paper gives the weights no values; these defaults are a starting
/// point, not tuned.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize, clap::Args)]
pub struct LossConfig {
    /// λ of (1−λ)·L1 + λ·(1−SSIM)
    #[arg(long, default_value_t = 0.2)]
    pub lambda_dssim: f32,
    /// λ1: normal prior loss L_n (0 disables)
    #[arg(long = "w-normal", id = "w_normal", default_value_t = 0.05)]
    #[serde(rename = "w_normal")]
    pub normal: f32,
    /// λ2: D-Normal loss L_dn (0 disables)
    #[arg(long = "w-dnormal", id = "w_dnormal", default_value_t = 0.05)]
    #[serde(rename = "w_dnormal")]
    pub dnormal: f32,
    /// λ3: confidence-weighted inverse-depth loss w_d·L_id (0 disables)
    #[arg(long = "w-inv-depth", id = "w_inv_depth", default_value_t = 0.5)]
    #[serde(rename = "w_inv_depth")]
    pub inv_depth: f32,
    /// Units of L_id: relative (divided by the view's median prior inverse depth, scale-free; ours) or absolute (reciprocal scene units, the paper's equation)
    #[arg(long, value_enum, default_value_t = InvDepthUnits::Relative)]
    #[serde(default)]
    pub inv_depth_units: InvDepthUnits,
    /// λs: flattening loss L_s (0 disables)
    #[arg(long = "w-flatten", id = "w_flatten", default_value_t = 1.0)]
    #[serde(rename = "w_flatten")]
    pub flatten: f32,
    /// `γ_d`, `τ` and the on/off switch of `w_d`.
    #[command(flatten)]
    #[serde(flatten)]
    pub confidence: Confidence,
    /// Geometry terms skip pixels with less accumulated opacity
    #[arg(
        long = "geometry-min-alpha",
        id = "geometry_min_alpha",
        default_value_t = 0.5
    )]
    #[serde(rename = "geometry_min_alpha")]
    pub min_alpha: f32,
    /// Border convention of the D-SSIM term: 3DGS's zero padding, so losses
    /// compare with published tools (the other conventions are for metrics).
    #[arg(skip)]
    #[serde(skip)]
    pub ssim: SsimConvention,
}

impl Default for LossConfig {
    fn default() -> LossConfig {
        crate::config::defaults()
    }
}

/// Per-view geometric priors (from the prior-alignment stage).
#[derive(Clone, Copy, Debug, Default)]
pub struct Priors<'a> {
    /// Camera-frame unit normals towards the camera, 3 channels; zero or
    /// non-finite where there is no prior.
    pub normal: Option<&'a ImageF32>,
    /// Metric-aligned inverse depth, 1 channel; ≤ 0 marks sky / no prior.
    pub inv_depth: Option<&'a ImageF32>,
}

/// Everything one evaluation of the objective reads.
#[derive(Clone, Copy, Debug)]
pub struct LossInputs<'a> {
    /// Rendered colour (3 channels), coverage, z-depth and unit normals.
    pub rgb: &'a ImageF32,
    pub alpha: &'a ImageF32,
    pub depth: &'a ImageF32,
    pub normal: &'a ImageF32,
    /// The photograph.
    pub target: &'a ImageF32,
    pub intrinsics: &'a Intrinsics,
    /// Pixels allowed in the geometry terms (`None`: all).
    pub mask: Option<&'a [bool]>,
    pub priors: Priors<'a>,
    /// Whether the geometry terms are switched on at this iteration.
    pub geometry: bool,
    /// The model's log-scales for `L_s` (`None` skips it).
    pub log_scales: Option<&'a [f32]>,
}

/// What the D-Normal loss compared against.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum DNormalTarget {
    Prior,
    /// The rendered normal with stopped gradient (no prior available).
    SelfSupervised,
}

/// Which terms contributed to this evaluation.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct ActiveTerms {
    pub normal: bool,
    pub dnormal: Option<DNormalTarget>,
    pub inv_depth: bool,
    pub confidence: bool,
    pub flatten: bool,
}

impl ActiveTerms {
    /// Which terms run, from the weights, which priors the view has,
    /// whether the geometry terms are on at this iteration and whether the
    /// model's scales are given (the one definition every engine uses).
    pub fn plan(
        cfg: &LossConfig,
        normal_prior: bool,
        inv_depth_prior: bool,
        geometry: bool,
        log_scales: bool,
    ) -> ActiveTerms {
        let geometry = geometry && (cfg.normal > 0.0 || cfg.dnormal > 0.0 || cfg.inv_depth > 0.0);
        let inv_depth = geometry && cfg.inv_depth > 0.0 && inv_depth_prior;
        ActiveTerms {
            normal: geometry && cfg.normal > 0.0 && normal_prior,
            dnormal: (geometry && cfg.dnormal > 0.0).then_some(if normal_prior {
                DNormalTarget::Prior
            } else {
                DNormalTarget::SelfSupervised
            }),
            inv_depth,
            confidence: inv_depth && cfg.confidence.enabled,
            flatten: cfg.flatten > 0.0 && log_scales,
        }
    }

    /// Whether any geometry term runs.
    pub fn geometry(&self) -> bool {
        self.normal || self.dnormal.is_some() || self.inv_depth
    }

    /// A short human-readable list, e.g. `rgb + L_dn(self) + L_s`.
    pub fn describe(&self) -> String {
        let mut s = String::from("rgb");
        if self.normal {
            s += " + L_n";
        }
        match self.dnormal {
            Some(DNormalTarget::Prior) => s += " + L_dn(prior)",
            Some(DNormalTarget::SelfSupervised) => s += " + L_dn(self)",
            None => {}
        }
        if self.inv_depth {
            s += if self.confidence {
                " + w_d*L_id"
            } else {
                " + L_id"
            };
        }
        if self.flatten {
            s += " + L_s";
        }
        s
    }
}

/// Unweighted term values (0 for inactive terms) and the weighted total.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LossTerms {
    pub l1: f64,
    pub ssim: f64,
    /// `(1−λ)·L1 + λ·(1−SSIM)`.
    pub rgb: f64,
    pub normal: f64,
    pub dnormal: f64,
    pub inv_depth: f64,
    pub flatten: f64,
    pub total: f64,
}

/// The objective's value and its gradients with respect to the rendered
/// maps (shapes as the inputs; `None` = zero) and the log-scales.
#[derive(Clone, Debug)]
pub struct LossOutput {
    pub terms: LossTerms,
    pub active: ActiveTerms,
    pub grad_rgb: ImageF32,
    pub grad_depth: Option<ImageF32>,
    pub grad_normal: Option<ImageF32>,
    pub grad_log_scales: Option<Vec<f32>>,
    /// `w_d` per pixel when the inverse-depth term ran.
    pub confidence: Option<ImageF32>,
}

/// Bad inputs the objective reports (mismatched map shapes).
#[derive(Debug, thiserror::Error)]
pub enum LossError {
    #[error(transparent)]
    Ssim(#[from] SsimError),
    #[error("{name} is {got:?} (width, height, channels), expected {want:?}")]
    Shape {
        name: &'static str,
        got: (usize, usize, usize),
        want: (usize, usize, usize),
    },
}

/// `img` is `w × h × c`, else [`LossError::Shape`] naming it.
pub fn check_shape(
    name: &'static str,
    img: &ImageF32,
    w: usize,
    h: usize,
    c: usize,
) -> Result<(), LossError> {
    let got = (img.width, img.height, img.channels);
    if got != (w, h, c) {
        return Err(LossError::Shape {
            name,
            got,
            want: (w, h, c),
        });
    }
    Ok(())
}

/// Evaluates the objective and its gradients.
pub fn evaluate(cfg: &LossConfig, inp: &LossInputs) -> Result<LossOutput, LossError> {
    let (w, h) = (inp.rgb.width, inp.rgb.height);
    check_shape("target image", inp.target, w, h, 3)?;
    check_shape("rendered rgb", inp.rgb, w, h, 3)?;
    check_shape("rendered alpha", inp.alpha, w, h, 1)?;
    check_shape("rendered depth", inp.depth, w, h, 1)?;
    check_shape("rendered normal", inp.normal, w, h, 3)?;
    if (
        inp.intrinsics.width as usize,
        inp.intrinsics.height as usize,
    ) != (w, h)
    {
        return Err(LossError::Shape {
            name: "camera intrinsics",
            got: (
                inp.intrinsics.width as usize,
                inp.intrinsics.height as usize,
                1,
            ),
            want: (w, h, 1),
        });
    }
    if let Some(m) = inp.mask
        && m.len() != w * h
    {
        return Err(LossError::Shape {
            name: "mask",
            got: (m.len(), 1, 1),
            want: (w, h, 1),
        });
    }
    if let Some(n) = inp.priors.normal {
        check_shape("normal prior", n, w, h, 3)?;
    }
    if let Some(d) = inp.priors.inv_depth {
        check_shape("inverse-depth prior", d, w, h, 1)?;
    }

    // Photometric term.
    let lam = cfg.lambda_dssim;
    let (l1, g_l1) = l1_with_grad(&inp.rgb.data, &inp.target.data);
    let mut terms = LossTerms {
        l1,
        ..LossTerms::default()
    };
    let mut grad_rgb: Vec<f32> = g_l1.iter().map(|g| (1.0 - lam) * g).collect();
    if lam > 0.0 {
        let (s, g_ssim) = ssim_with_grad(inp.rgb, inp.target, cfg.ssim)?;
        terms.ssim = s;
        for (o, g) in grad_rgb.iter_mut().zip(&g_ssim.data) {
            *o -= lam * g;
        }
    } else {
        terms.ssim = f64::NAN;
    }
    terms.rgb = (1.0 - lam as f64) * l1
        + if lam > 0.0 {
            lam as f64 * (1.0 - terms.ssim)
        } else {
            0.0
        };
    terms.total = terms.rgb;

    let active = ActiveTerms::plan(
        cfg,
        inp.priors.normal.is_some(),
        inp.priors.inv_depth.is_some(),
        inp.geometry,
        inp.log_scales.is_some(),
    );
    let mut grad_depth: Option<Vec<f32>> = None;
    let mut grad_normal: Option<Vec<f32>> = None;
    let mut confidence = None;
    let add = |acc: &mut Option<Vec<f32>>, g: &[f32], weight: f32| {
        let acc = acc.get_or_insert_with(|| vec![0.0; g.len()]);
        for (a, &v) in acc.iter_mut().zip(g) {
            *a += weight * v;
        }
    };

    if active.geometry() {
        let supervise: Vec<bool> = (0..w * h)
            .map(|p| {
                inp.mask.is_none_or(|m| m[p])
                    && inp.alpha.data[p] >= cfg.min_alpha
                    && inp
                        .priors
                        .inv_depth
                        .is_none_or(|d| prior_is_valid(d.data[p]))
            })
            .collect();
        if active.normal
            && let Some(prior) = inp.priors.normal
        {
            let out = normal_prior_loss(&inp.normal.data, &prior.data, &supervise);
            terms.normal = out.value;
            terms.total += cfg.normal as f64 * out.value;
            add(&mut grad_normal, &out.grad, cfg.normal);
        }
        if active.dnormal.is_some() {
            // The rendered normal is only read here, so no gradient flows
            // into it: the stop-gradient of the self-supervised variant.
            let target = inp.priors.normal.unwrap_or(inp.normal);
            let out = dnormal_loss(
                &inp.depth.data,
                inp.intrinsics,
                &supervise,
                &target.data,
                &supervise,
            );
            terms.dnormal = out.value;
            terms.total += cfg.dnormal as f64 * out.value;
            add(&mut grad_depth, &out.grad, cfg.dnormal);
        }
        if active.inv_depth
            && let Some(prior) = inp.priors.inv_depth
        {
            let out = inverse_depth_loss(
                &inp.depth.data,
                &prior.data,
                &supervise,
                (w, h),
                &cfg.confidence,
                cfg.inv_depth_units.scale(&prior.data, inp.mask),
            );
            terms.inv_depth = out.loss.value;
            terms.total += cfg.inv_depth as f64 * out.loss.value;
            add(&mut grad_depth, &out.loss.grad, cfg.inv_depth);
            confidence = Some(ImageF32::from_vec(w, h, 1, out.confidence));
        }
    }
    let mut grad_log_scales = None;
    if active.flatten
        && let Some(ls) = inp.log_scales
    {
        let (v, g) = flatten_loss(ls);
        terms.flatten = v;
        terms.total += cfg.flatten as f64 * v;
        grad_log_scales = Some(g.iter().map(|x| cfg.flatten * x).collect());
    }
    Ok(LossOutput {
        terms,
        active,
        grad_rgb: ImageF32::from_vec(w, h, 3, grad_rgb),
        grad_depth: grad_depth.map(|g| ImageF32::from_vec(w, h, 1, g)),
        grad_normal: grad_normal.map(|g| ImageF32::from_vec(w, h, 3, g)),
        grad_log_scales,
        confidence,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Fixture {
        rgb: ImageF32,
        alpha: ImageF32,
        depth: ImageF32,
        normal: ImageF32,
        target: ImageF32,
        k: Intrinsics,
        prior_n: ImageF32,
        prior_inv: ImageF32,
        log_scales: Vec<f32>,
    }

    fn fixture() -> Fixture {
        let (w, h) = (13, 12);
        let n = w * h;
        let wave = |i: usize, f: f32| ((i as f32 + 1.0) * f).sin();
        let unit = |v: [f32; 3]| {
            let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            [v[0] / l, v[1] / l, v[2] / l]
        };
        let normals = |f: f32| -> Vec<f32> {
            (0..n)
                .flat_map(|p| unit([0.3 * wave(p, f), 0.3 * wave(p, 1.7 * f), -1.0]))
                .collect()
        };
        let depth: Vec<f32> = (0..n)
            .map(|p| 3.0 + 0.02 * (p % w) as f32 + 0.2 * wave(p, 0.31))
            .collect();
        let mut prior_inv: Vec<f32> = depth
            .iter()
            .enumerate()
            .map(|(p, d)| 1.0 / (d * (1.0 + 0.05 * wave(p, 0.9))))
            .collect();
        prior_inv[5] = 0.0; // a sky pixel
        let mut alpha: Vec<f32> = (0..n).map(|p| 0.8 + 0.19 * wave(p, 0.5)).collect();
        alpha[30] = 0.1; // barely covered
        Fixture {
            rgb: ImageF32::from_vec(
                w,
                h,
                3,
                (0..3 * n).map(|i| 0.5 + 0.4 * wave(i, 0.77)).collect(),
            ),
            alpha: ImageF32::from_vec(w, h, 1, alpha),
            depth: ImageF32::from_vec(w, h, 1, depth),
            normal: ImageF32::from_vec(w, h, 3, normals(0.43)),
            target: ImageF32::from_vec(
                w,
                h,
                3,
                (0..3 * n).map(|i| 0.5 + 0.4 * wave(i, 0.23)).collect(),
            ),
            k: Intrinsics {
                width: w as u32,
                height: h as u32,
                fx: 15.0,
                fy: 15.0,
                cx: 6.5,
                cy: 6.0,
            },
            prior_n: ImageF32::from_vec(w, h, 3, normals(0.61)),
            prior_inv: ImageF32::from_vec(w, h, 1, prior_inv),
            log_scales: (0..30).map(|i| -2.0 + wave(i, 0.37)).collect(),
        }
    }

    fn inputs<'a>(f: &'a Fixture, priors: bool, mask: Option<&'a [bool]>) -> LossInputs<'a> {
        LossInputs {
            rgb: &f.rgb,
            alpha: &f.alpha,
            depth: &f.depth,
            normal: &f.normal,
            target: &f.target,
            intrinsics: &f.k,
            mask,
            priors: if priors {
                Priors {
                    normal: Some(&f.prior_n),
                    inv_depth: Some(&f.prior_inv),
                }
            } else {
                Priors::default()
            },
            geometry: true,
            log_scales: Some(&f.log_scales),
        }
    }

    /// Central difference of the total along one entry of one buffer.
    fn fd(f: &Fixture, cfg: &LossConfig, which: &str, i: usize, eps: f32) -> f64 {
        let eval = |delta: f32| {
            let mut g = Fixture { ..clone(f) };
            match which {
                "rgb" => g.rgb.data[i] += delta,
                "depth" => g.depth.data[i] += delta,
                "normal" => g.normal.data[i] += delta,
                "scales" => g.log_scales[i] += delta,
                _ => unreachable!(),
            }
            evaluate(cfg, &inputs(&g, true, None)).unwrap().terms.total
        };
        (eval(eps) - eval(-eps)) / (2.0 * eps as f64)
    }

    fn clone(f: &Fixture) -> Fixture {
        Fixture {
            rgb: f.rgb.clone(),
            alpha: f.alpha.clone(),
            depth: f.depth.clone(),
            normal: f.normal.clone(),
            target: f.target.clone(),
            k: f.k,
            prior_n: f.prior_n.clone(),
            prior_inv: f.prior_inv.clone(),
            log_scales: f.log_scales.clone(),
        }
    }

    #[test]
    fn total_gradient_matches_finite_differences() {
        let f = fixture();
        // Confidence off: w_d is a stop-gradient weight, so a finite
        // difference of the total would see its variation; the weighted
        // gradient is checked in inverse_depth's own tests.
        let cfg = LossConfig {
            confidence: Confidence {
                enabled: false,
                ..Confidence::default()
            },
            ..LossConfig::default()
        };
        let out = evaluate(&cfg, &inputs(&f, true, None)).unwrap();
        let gd = out.grad_depth.as_ref().unwrap();
        let gn = out.grad_normal.as_ref().unwrap();
        let gs = out.grad_log_scales.as_ref().unwrap();
        for (which, grad, idx) in [
            ("rgb", &out.grad_rgb.data, vec![0usize, 17, 200, 401]),
            ("depth", &gd.data, vec![14, 27, 40, 66, 100]),
            ("normal", &gn.data, vec![45, 46, 47, 300]),
            ("scales", gs, vec![0, 4, 29]),
        ] {
            for i in idx {
                let want = fd(&f, &cfg, which, i, 2e-4);
                let got = grad[i] as f64;
                assert!(
                    (want - got).abs() < 1e-4 + 2e-2 * want.abs(),
                    "{which}[{i}]: fd {want} vs analytic {got}"
                );
            }
        }
    }

    #[test]
    fn active_terms_follow_weights_priors_and_schedule() {
        let f = fixture();
        let cfg = LossConfig::default();
        let with = evaluate(&cfg, &inputs(&f, true, None)).unwrap();
        assert_eq!(
            with.active.describe(),
            "rgb + L_n + L_dn(prior) + L_id + L_s"
        );
        let paper = LossConfig {
            confidence: Confidence {
                enabled: true,
                ..Confidence::default()
            },
            ..cfg
        };
        assert_eq!(
            evaluate(&paper, &inputs(&f, true, None))
                .unwrap()
                .active
                .describe(),
            "rgb + L_n + L_dn(prior) + w_d*L_id + L_s"
        );
        let without = evaluate(&cfg, &inputs(&f, false, None)).unwrap();
        assert_eq!(without.active.describe(), "rgb + L_dn(self) + L_s");
        assert!(
            without.grad_normal.is_none(),
            "self-supervised target must not get gradient"
        );
        assert!(without.terms.dnormal > 0.0);
        let mut early = inputs(&f, true, None);
        early.geometry = false;
        let early = evaluate(&cfg, &early).unwrap();
        assert_eq!(early.active.describe(), "rgb + L_s");
        assert!(early.grad_depth.is_none());
        let rgb_only = LossConfig {
            normal: 0.0,
            dnormal: 0.0,
            inv_depth: 0.0,
            flatten: 0.0,
            ..cfg
        };
        let out = evaluate(&rgb_only, &inputs(&f, true, None)).unwrap();
        assert_eq!(out.active.describe(), "rgb");
        assert!((out.terms.total - out.terms.rgb).abs() < 1e-12);
        assert!((out.terms.rgb - (0.8 * out.terms.l1 + 0.2 * (1.0 - out.terms.ssim))).abs() < 1e-8);
    }

    #[test]
    fn masked_sky_and_uncovered_pixels_get_no_geometry_gradient() {
        let f = fixture();
        let (w, h) = (f.rgb.width, f.rgb.height);
        let mut mask = vec![true; w * h];
        // Mask out a 3x3 block; its centre (6, 6) is then isolated from
        // every supervised pixel's stencil.
        for y in 5..8 {
            for x in 5..8 {
                mask[y * w + x] = false;
            }
        }
        let cfg = LossConfig::default();
        let out = evaluate(&cfg, &inputs(&f, true, Some(&mask))).unwrap();
        let gd = out.grad_depth.unwrap();
        let gn = out.grad_normal.unwrap();
        let centre = 6 * w + 6;
        assert_eq!(gd.data[centre], 0.0);
        assert_eq!(&gn.data[3 * centre..3 * centre + 3], &[0.0; 3]);
        // Sky (prior inverse depth 0) and low coverage are excluded too.
        for p in [5, 30] {
            assert_eq!(&gn.data[3 * p..3 * p + 3], &[0.0; 3], "pixel {p}");
            assert_eq!(out.confidence.as_ref().unwrap().data[p], 0.0);
        }
        // ...but the photometric gradient still reaches them.
        assert!(
            out.grad_rgb.data[3 * centre..3 * centre + 3]
                .iter()
                .any(|&g| g != 0.0)
        );
    }

    #[test]
    fn mismatched_shapes_are_reported() {
        let f = fixture();
        let small = ImageF32::zeros(4, 4, 3);
        let mut inp = inputs(&f, true, None);
        inp.target = &small;
        let err = evaluate(&LossConfig::default(), &inp)
            .unwrap_err()
            .to_string();
        assert!(err.contains("target image"), "{err}");
    }
}
