//! Geometry accuracy of a reconstructed surface against a ground-truth point
//! cloud, Tanks-and-Temples style (as CityGaussian and UrbanGS report it on
//! GauU-Scene):
//!
//! 1. the mesh is sampled evenly (`n_vertices + n_faces` points by default);
//! 2. optionally the samples are aligned to the ground truth by ICP with
//!    scale ([`super::icp`]);
//! 3. both clouds are cropped to an optional volume and voxel-downsampled
//!    to `dTau / 2`;
//! 4. nearest-neighbour distances both ways with a k-d tree give
//!    precision (prediction → GT) and recall (GT → prediction) at `dTau`,
//!    strict `d < dTau`, and `F1 = 2PR / (P + R)`.
//!
//! `dTau` defaults to `1.5 ×` the mean nearest-neighbour distance within the
//! (cropped) ground truth, i.e. a threshold tied to the scan density.

use std::collections::HashMap;
use std::num::NonZero;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::error_map::{MissBands, ScoredClouds};
use super::icp::{IcpOptions, Similarity, icp_point_to_point};
use crate::mesh::TriangleMesh;
use crate::mesh::sample::sample_surface;

pub type Point = [f64; 3];

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GeometryError {
    #[error("the {0} point cloud is empty{1}")]
    Empty(&'static str, &'static str),
    #[error("invalid geometry evaluation setting: {0}")]
    Invalid(String),
}

/// A region of interest both clouds are restricted to.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum CropVolume {
    /// Axis-aligned box, bounds inclusive.
    Aabb { min: Point, max: Point },
    /// A prism: a simple polygon in the xy plane extruded over `[z_min, z_max]`
    /// (Open3D's `SelectionPolygonVolume` with `orthogonal_axis = "Z"`).
    Polygon {
        xy: Vec<[f64; 2]>,
        z_min: f64,
        z_max: f64,
    },
}

impl CropVolume {
    pub fn validate(&self) -> Result<(), GeometryError> {
        let bad = |m: String| Err(GeometryError::Invalid(m));
        match self {
            CropVolume::Aabb { min, max } => {
                if (0..3).any(|i| min[i].is_nan() || max[i].is_nan() || min[i] > max[i]) {
                    return bad(format!(
                        "crop box min {min:?} must be <= max {max:?} on every axis"
                    ));
                }
            }
            CropVolume::Polygon { xy, z_min, z_max } => {
                if xy.len() < 3 {
                    return bad(format!(
                        "crop polygon needs at least 3 vertices, got {}",
                        xy.len()
                    ));
                }
                if z_min.is_nan() || z_max.is_nan() || z_min > z_max {
                    return bad(format!("crop polygon z range [{z_min}, {z_max}] is empty"));
                }
            }
        }
        Ok(())
    }

    /// The box `minx,miny,minz,maxx,maxy,maxz` (a stage's `--crop`),
    /// checked.
    pub fn aabb_from_bounds(v: &[f64]) -> Result<CropVolume, GeometryError> {
        let [x0, y0, z0, x1, y1, z1] = v else {
            return Err(GeometryError::Invalid(format!(
                "crop needs 6 numbers (minx,miny,minz,maxx,maxy,maxz), got {}",
                v.len()
            )));
        };
        let c = CropVolume::Aabb {
            min: [*x0, *y0, *z0],
            max: [*x1, *y1, *z1],
        };
        c.validate()?;
        Ok(c)
    }

    pub fn contains(&self, p: &Point) -> bool {
        match self {
            CropVolume::Aabb { min, max } => (0..3).all(|i| p[i] >= min[i] && p[i] <= max[i]),
            CropVolume::Polygon { xy, z_min, z_max } => {
                p[2] >= *z_min && p[2] <= *z_max && point_in_polygon(xy, p[0], p[1])
            }
        }
    }

    pub fn crop(&self, pts: &[Point]) -> Vec<Point> {
        pts.iter().filter(|p| self.contains(p)).copied().collect()
    }
}

/// Even-odd crossing test.
fn point_in_polygon(poly: &[[f64; 2]], x: f64, y: f64) -> bool {
    let mut inside = false;
    let mut j = poly.len() - 1;
    for i in 0..poly.len() {
        let ([xi, yi], [xj, yj]) = (poly[i], poly[j]);
        if (yi > y) != (yj > y) && x < (xj - xi) * (y - yi) / (yj - yi) + xi {
            inside = !inside;
        }
        j = i;
    }
    inside
}

/// Replaces all points in each cubic voxel of side `voxel` by their mean
/// (Open3D's `voxel_down_sample`). Output is ordered by voxel index so it is
/// deterministic.
pub fn voxel_downsample(pts: &[Point], voxel: f64) -> Vec<Point> {
    assert!(voxel > 0.0, "voxel size must be positive");
    let mut cells: HashMap<[i64; 3], ([f64; 3], usize)> = HashMap::new();
    for p in pts {
        let key = [0, 1, 2].map(|i| (p[i] / voxel).floor() as i64);
        let e = cells.entry(key).or_insert(([0.0; 3], 0));
        for (acc, v) in e.0.iter_mut().zip(p) {
            *acc += v;
        }
        e.1 += 1;
    }
    let mut cells: Vec<_> = cells.into_iter().collect();
    cells.sort_unstable_by_key(|(k, _)| *k);
    cells
        .into_iter()
        .map(|(_, (s, n))| s.map(|v| v / n as f64))
        .collect()
}

/// A k-d tree over a point cloud for nearest-neighbour distances.
pub struct PointIndex {
    tree: ImmutableKdTree<f64, 3>,
    len: usize,
}

impl PointIndex {
    pub fn new(pts: &[Point]) -> Result<PointIndex, GeometryError> {
        if pts.is_empty() {
            return Err(GeometryError::Empty("indexed", ""));
        }
        let tree = ImmutableKdTree::new_from_slice(pts)
            .map_err(|e| GeometryError::Invalid(format!("building the k-d tree: {e:?}")))?;
        Ok(PointIndex {
            tree,
            len: pts.len(),
        })
    }

    /// Distance and index of the nearest indexed point.
    pub fn nearest(&self, q: &Point) -> (f64, usize) {
        let n = self
            .tree
            .query(q)
            .nearest_one::<SquaredEuclidean<f64>>()
            .execute();
        (n.distance.sqrt(), n.item as usize)
    }

    /// Nearest distance for every query point, in parallel.
    pub fn distances(&self, queries: &[Point]) -> Vec<f64> {
        queries.par_iter().map(|q| self.nearest(q).0).collect()
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

/// Mean distance from each point to the nearest *other* point of the same
/// cloud (duplicates count as distance 0).
pub fn mean_nn_distance(pts: &[Point]) -> Result<f64, GeometryError> {
    if pts.len() < 2 {
        return Err(GeometryError::Empty(
            "ground-truth",
            " (need two points for a spacing)",
        ));
    }
    let index = PointIndex::new(pts)?;
    let two = NonZero::new(2).expect("2 > 0");
    // The queries run in parallel, the sum in point order: a parallel sum
    // would make dTau's last digits depend on scheduling.
    let spacing: Vec<f64> = pts
        .par_iter()
        .map(|q| {
            let nn = index
                .tree
                .query(q)
                .nearest_n::<SquaredEuclidean<f64>>(two)
                .execute();
            nn.last().map_or(0.0, |r| r.distance.sqrt())
        })
        .collect();
    Ok(spacing.iter().sum::<f64>() / pts.len() as f64)
}

/// Precision, recall and F1 at one threshold.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Prf {
    pub tau: f64,
    pub precision: f64,
    pub recall: f64,
    pub f1: f64,
}

/// Distances both ways between a prediction and the ground truth; the
/// scores for any threshold follow without new queries.
#[derive(Clone, Debug)]
pub struct BidirectionalDistances {
    /// For each prediction point, distance to the nearest GT point.
    pub pred_to_gt: Vec<f64>,
    /// For each GT point, distance to the nearest prediction point.
    pub gt_to_pred: Vec<f64>,
}

impl BidirectionalDistances {
    pub fn compute(pred: &[Point], gt: &[Point]) -> Result<BidirectionalDistances, GeometryError> {
        if pred.is_empty() {
            return Err(GeometryError::Empty(
                "predicted",
                " (the mesh has no surface inside the crop volume)",
            ));
        }
        if gt.is_empty() {
            return Err(GeometryError::Empty(
                "ground-truth",
                " (check the crop volume and transform)",
            ));
        }
        let (gt_index, pred_index) = rayon::join(|| PointIndex::new(gt), || PointIndex::new(pred));
        Ok(BidirectionalDistances {
            pred_to_gt: gt_index?.distances(pred),
            gt_to_pred: pred_index?.distances(gt),
        })
    }

    /// Scores at `tau` with the strict rule `d < tau`.
    pub fn prf(&self, tau: f64) -> Prf {
        let frac = |d: &[f64]| d.iter().filter(|&&x| x < tau).count() as f64 / d.len() as f64;
        let (precision, recall) = (frac(&self.pred_to_gt), frac(&self.gt_to_pred));
        let f1 = if precision + recall > 0.0 {
            2.0 * precision * recall / (precision + recall)
        } else {
            0.0
        };
        Prf {
            tau,
            precision,
            recall,
            f1,
        }
    }

    /// Mean of both directions' mean distances ("Chamfer-L1").
    pub fn chamfer_l1(&self) -> f64 {
        let mean = |d: &[f64]| d.iter().sum::<f64>() / d.len() as f64;
        0.5 * (mean(&self.pred_to_gt) + mean(&self.gt_to_pred))
    }
}

/// Settings of [`evaluate_mesh`]; every field has a benchmark-style default.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GeometryEvalOptions {
    /// The threshold; `None` = `1.5 ×` mean NN spacing of the cropped GT.
    pub dtau: Option<f64>,
    /// Surface samples; `None` = `n_vertices + n_faces`.
    pub samples: Option<usize>,
    pub crop: Option<CropVolume>,
    /// Voxel-downsample both clouds to `dTau / 2` before the distances.
    pub downsample: bool,
    /// ICP refinement of the prediction onto the GT; off by default.
    pub icp: Option<IcpOptions>,
    pub seed: u64,
}

impl Default for GeometryEvalOptions {
    fn default() -> Self {
        GeometryEvalOptions {
            dtau: None,
            samples: None,
            crop: None,
            downsample: true,
            icp: None,
            seed: 0,
        }
    }
}

impl GeometryEvalOptions {
    /// The dTau [`evaluate_mesh`] scores `gt` (uncropped) with: the given
    /// one, else [`default_dtau`] of the GT inside the crop box. A caller
    /// that needs it up front (to size ICP's radius) asks this.
    pub fn resolve_dtau(&self, gt: &[Point]) -> Result<f64, GeometryError> {
        match (self.dtau, &self.crop) {
            (Some(t), _) => Ok(t),
            (None, Some(c)) => default_dtau(&c.crop(gt)),
            (None, None) => default_dtau(gt),
        }
    }

    /// Turns ICP on, ignoring pairs more than `k` dTau apart. ICP needs its
    /// radius up front, so dTau is fixed here (by [`Self::resolve_dtau`]).
    pub fn with_icp_within(mut self, gt: &[Point], k: f64) -> Result<Self, GeometryError> {
        let dtau = self.resolve_dtau(gt)?;
        self.dtau = Some(dtau);
        self.icp = Some(IcpOptions::new(k * dtau));
        Ok(self)
    }
}

/// The default threshold: `1.5 ×` the mean nearest-neighbour spacing of
/// the (cropped) GT points.
pub fn default_dtau(gt: &[Point]) -> Result<f64, GeometryError> {
    Ok(1.5 * mean_nn_distance(gt)?)
}

/// What [`evaluate_mesh`] measured.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GeometryReport {
    pub dtau: f64,
    pub precision: f64,
    pub recall: f64,
    pub f1: f64,
    pub chamfer_l1: f64,
    /// Points compared after sampling, cropping and downsampling.
    pub n_pred: usize,
    pub n_gt: usize,
    /// The alignment ICP applied to the prediction, if it ran.
    pub icp: Option<Similarity>,
    /// How far the prediction points that miss the GT miss it.
    #[serde(default)]
    pub precision_misses: MissBands,
}

/// The full protocol of the module docs.
pub fn evaluate_mesh(
    mesh: &TriangleMesh,
    gt: &[Point],
    opts: &GeometryEvalOptions,
) -> Result<GeometryReport, GeometryError> {
    evaluate_mesh_clouds(mesh, gt, opts).map(|(r, _)| r)
}

/// [`evaluate_mesh`], also returning the clouds it scored (for
/// [`super::error_map::top_down`]).
pub fn evaluate_mesh_clouds(
    mesh: &TriangleMesh,
    gt: &[Point],
    opts: &GeometryEvalOptions,
) -> Result<(GeometryReport, ScoredClouds), GeometryError> {
    if let Some(c) = &opts.crop {
        c.validate()?;
    }
    if let Some(t) = opts.dtau
        && !(t > 0.0 && t.is_finite())
    {
        return Err(GeometryError::Invalid(format!(
            "dTau must be a positive number, got {t}"
        )));
    }
    let n = opts
        .samples
        .unwrap_or(mesh.positions.len() + mesh.triangles.len());
    let mut pred = sample_surface(mesh, n, opts.seed);
    if pred.is_empty() {
        return Err(GeometryError::Empty("predicted", " (the mesh has no area)"));
    }
    let crop = |pts: Vec<Point>| match &opts.crop {
        Some(c) => c.crop(&pts),
        None => pts,
    };
    let gt = crop(gt.to_vec());
    let dtau = match opts.dtau {
        Some(t) => t,
        None => default_dtau(&gt)?,
    };
    let icp = match &opts.icp {
        Some(o) => {
            let s = icp_point_to_point(&pred, &gt, o)?;
            pred.iter_mut().for_each(|p| *p = s.apply(p));
            Some(s)
        }
        None => None,
    };
    let pred = crop(pred);
    let (pred, gt) = if opts.downsample {
        (
            voxel_downsample(&pred, dtau / 2.0),
            voxel_downsample(&gt, dtau / 2.0),
        )
    } else {
        (pred, gt)
    };
    let d = BidirectionalDistances::compute(&pred, &gt)?;
    let s = d.prf(dtau);
    let report = GeometryReport {
        dtau,
        precision: s.precision,
        recall: s.recall,
        f1: s.f1,
        chamfer_l1: d.chamfer_l1(),
        n_pred: pred.len(),
        n_gt: gt.len(),
        icp,
        precision_misses: MissBands::of(&d.pred_to_gt, dtau),
    };
    let clouds = ScoredClouds {
        pred,
        gt,
        distances: d,
        dtau,
    };
    Ok((report, clouds))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(n: usize, step: f64, z: f64) -> Vec<Point> {
        let mut v = Vec::new();
        for i in 0..n {
            for j in 0..n {
                v.push([i as f64 * step, j as f64 * step, z]);
            }
        }
        v
    }

    #[test]
    fn offset_planes_have_known_scores() {
        let gt = grid(20, 0.1, 0.0);
        // Prediction: the same grid lifted by 0.05, plus 100 far outliers.
        let mut pred = grid(20, 0.1, 0.05);
        pred.extend((0..100).map(|i| [i as f64, 50.0, 50.0]));
        let d = BidirectionalDistances::compute(&pred, &gt).unwrap();
        let s = d.prf(0.06);
        assert!((s.precision - 400.0 / 500.0).abs() < 1e-12);
        assert_eq!(s.recall, 1.0);
        assert!((s.f1 - 2.0 * 0.8 / 1.8).abs() < 1e-12);
        // Strict inequality: distance exactly 0.05 does not count at tau 0.05.
        assert_eq!(d.prf(0.05).recall, 0.0);
        assert!((mean_nn_distance(&gt).unwrap() - 0.1).abs() < 1e-12);
    }

    #[test]
    fn mean_spacing_is_bit_identical_across_thread_counts() {
        // Irregular spacings, so a different summation order shows in the bits.
        let pts: Vec<Point> = (0..60_000u64)
            .map(|i| {
                let h = i.wrapping_mul(0x9e37_79b9_7f4a_7c15);
                let f = |s: u32| ((h >> s) & 0xffff) as f64 / 65536.0;
                [f(0) * 10.0, f(16) * 10.0, f(32) * 1e-3 + (i as f64).sqrt()]
            })
            .collect();
        let on = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| mean_nn_distance(&pts).unwrap())
        };
        let one = on(1);
        for threads in [2, 3, 7] {
            assert_eq!(on(threads).to_bits(), one.to_bits(), "{threads} threads");
        }
    }

    #[test]
    fn voxel_downsample_averages_cells() {
        let pts = vec![
            [0.1, 0.1, 0.1],
            [0.3, 0.3, 0.3],
            [1.5, 0.0, 0.0],
            [-0.5, 0.0, 0.0],
        ];
        let out = voxel_downsample(&pts, 1.0);
        assert_eq!(out.len(), 3);
        assert!(out.contains(&[0.2, 0.2, 0.2]));
        assert!(out.contains(&[-0.5, 0.0, 0.0]));
    }

    #[test]
    fn crop_volumes() {
        let b = CropVolume::Aabb {
            min: [0.0; 3],
            max: [1.0; 3],
        };
        assert!(b.contains(&[0.5, 1.0, 0.0]) && !b.contains(&[0.5, 1.1, 0.0]));
        // An L-shaped polygon: the notch at (1.5, 1.5) is outside.
        let l = CropVolume::Polygon {
            xy: vec![
                [0.0, 0.0],
                [2.0, 0.0],
                [2.0, 1.0],
                [1.0, 1.0],
                [1.0, 2.0],
                [0.0, 2.0],
            ],
            z_min: -1.0,
            z_max: 1.0,
        };
        assert!(l.contains(&[0.5, 1.5, 0.0]) && l.contains(&[1.5, 0.5, 0.0]));
        assert!(!l.contains(&[1.5, 1.5, 0.0]) && !l.contains(&[0.5, 0.5, 2.0]));
        let bad = CropVolume::Aabb {
            min: [1.0; 3],
            max: [0.0; 3],
        };
        assert!(bad.validate().is_err());
    }

    #[test]
    fn evaluate_plane_mesh_against_its_own_samples() {
        // A unit square mesh against a dense grid on it: perfect scores.
        let mesh = TriangleMesh {
            positions: vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [1.0, 1.0, 0.0],
                [0.0, 1.0, 0.0],
            ],
            colors: vec![],
            triangles: vec![[0, 1, 2], [0, 2, 3]],
        };
        let gt = grid(51, 0.02, 0.0);
        let opts = GeometryEvalOptions {
            samples: Some(20000),
            ..Default::default()
        };
        let r = evaluate_mesh(&mesh, &gt, &opts).unwrap();
        assert!((r.dtau - 0.03).abs() < 1e-9);
        assert_eq!(r.precision, 1.0);
        assert!(r.recall > 0.99, "{r:?}");
        // Moving the GT away by more than dTau gives zero.
        let far: Vec<_> = gt.iter().map(|p| [p[0], p[1], 0.5]).collect();
        assert_eq!(evaluate_mesh(&mesh, &far, &opts).unwrap().f1, 0.0);
        let empty_crop = GeometryEvalOptions {
            crop: Some(CropVolume::Aabb {
                min: [5.0; 3],
                max: [6.0; 3],
            }),
            dtau: Some(0.1),
            ..opts
        };
        assert!(matches!(
            evaluate_mesh(&mesh, &gt, &empty_crop),
            Err(GeometryError::Empty(..))
        ));
    }
}
