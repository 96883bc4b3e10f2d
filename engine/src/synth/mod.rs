//! The synthetic city: a procedural drone survey of a city with exact
//! ground truth, the default scene of the pipeline and the testbed of every
//! later stage.
//!
//! * [`city`] lays out blocks, buildings, trees and cars from the seed;
//!   [`primitives`] are the analytic shapes, [`bvh`] accelerates rays over
//!   them, [`scene`] bundles both with [`texture`]s and [`shading`];
//! * [`rig`] plans the aerial camera rig and the train/val split;
//! * [`render`] is the exact CPU ray caster (colour, z-depth, normals);
//! * [`sfm`] simulates COLMAP's sparse output, [`priors`] monocular priors,
//!   [`gt`] the dense point cloud and the mesh, [`Synth::eval_crop`] the
//!   region geometry is scored in; [`presets`] name configs.
//!
//! Everything is a pure function of ([`SynthConfig`], seed): same seed,
//! same bits, for any thread count. No file I/O here; the `urbangs-synth`
//! stage writes the dataset.

pub mod bvh;
pub mod city;
pub mod gt;
pub mod noise;
pub mod presets;
pub mod primitives;
pub mod priors;
pub mod render;
pub mod rig;
pub mod scene;
pub mod sfm;
pub mod shading;
pub mod texture;

use glam::DVec2;

pub use presets::{GtParams, Preset, SynthConfig};
pub use render::ViewRender;
pub use rig::{Split, View, ViewKind};
pub use scene::Scene;
pub use sfm::SfmModel;

use crate::camera::Camera;
use crate::metrics::geometry::CropVolume;

/// A generated city with its camera rig; products are computed on demand
/// so a caller can stream views to disk one at a time.
pub struct Synth {
    pub config: SynthConfig,
    pub seed: u64,
    pub scene: Scene,
    pub views: Vec<View>,
}

impl Synth {
    pub fn new(config: SynthConfig, seed: u64) -> Synth {
        let geometry = city::generate(&config.city, seed);
        let lighting = shading::Lighting::new(seed, config.sun_elevation_deg);
        let scene = Scene::new(geometry, lighting, seed);
        let views = rig::plan(
            &config.rig,
            config.render.intrinsics(),
            scene.layout.footprint(),
            seed,
        );
        Synth {
            config,
            seed,
            scene,
            views,
        }
    }

    /// The views of one split, in flight order.
    pub fn split(&self, split: Split) -> Vec<&View> {
        self.views.iter().filter(|v| v.split == split).collect()
    }

    /// Ground region sampled for SfM points and the dense cloud: the city
    /// footprint grown by `gt.ground_margin` of its size on every side.
    pub fn sample_area(&self) -> (DVec2, DVec2) {
        let (lo, hi) = self.scene.layout.footprint();
        let m = (hi - lo) * self.config.gt.ground_margin;
        (lo - m, hi + m)
    }

    /// The region the geometry is scored in (Tanks-and-Temples' crop
    /// volume): the dense cloud's ground extent ([`Self::sample_area`]) in
    /// x and y, so the ground the cameras see beyond it (which has no GT
    /// points) is not counted against precision. In z it reaches one city
    /// size below the ground and above the tallest shape, so floaters stay
    /// counted.
    pub fn eval_crop(&self) -> CropVolume {
        let (lo, hi) = self.sample_area();
        let reach = (hi - lo).max_element();
        let b = &self.scene.bounds;
        CropVolume::Aabb {
            min: [lo.x, lo.y, b.min.z - reach],
            max: [hi.x, hi.y, b.max.z + reach],
        }
    }

    pub fn render(&self, view: &View) -> ViewRender {
        render::render(
            &self.scene,
            &view.camera,
            self.config.render.samples_per_axis,
        )
    }

    /// Simulated SfM over the training views (track view ordinals index
    /// `self.split(Split::Train)`).
    pub fn sfm(&self) -> SfmModel {
        let cams: Vec<Camera> = self.split(Split::Train).iter().map(|v| v.camera).collect();
        sfm::simulate(
            &self.scene,
            &cams,
            self.sample_area(),
            &self.config.sfm,
            self.seed,
        )
    }

    /// Simulated monocular priors `(depth HxW, normal HxWx3)` of a view.
    pub fn priors(&self, view: &View, render: &ViewRender) -> (Vec<f32>, Vec<f32>) {
        let (w, h) = (render.rgb.width, render.rgb.height);
        let s = noise::hash(self.seed, &[0x7072_696f, view.index as u64]);
        (
            priors::depth_prior(&render.depth, w, h, &self.config.priors, s),
            priors::normal_prior(&render.normal, w, h, &self.config.priors, s ^ 1),
        )
    }

    /// Dense ground-truth points seen by any view.
    pub fn dense_points(&self) -> Vec<gt::SurfacePoint> {
        let cams: Vec<Camera> = self.views.iter().map(|v| v.camera).collect();
        gt::dense_points(
            &self.scene,
            &cams,
            self.sample_area(),
            self.config.gt.point_spacing,
        )
    }

    pub fn mesh(&self) -> gt::TriMesh {
        gt::mesh(&self.scene, self.config.gt.mesh_segments)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> Synth {
        Synth::new(SynthConfig::preset(Preset::Tiny), 3)
    }

    #[test]
    fn presets_have_the_documented_view_counts() {
        let count = |p| Synth::new(SynthConfig::preset(p), 0).views.len();
        assert_eq!(count(Preset::Tiny), 24);
        assert_eq!(count(Preset::Small), 120);
        assert!(count(Preset::City) >= 400);
        let s = tiny();
        let val = s.split(Split::Val).len();
        assert_eq!(val, 3);
        assert!(s.views.iter().any(|v| v.kind == ViewKind::Orbit));
    }

    #[test]
    fn results_do_not_depend_on_the_thread_count() {
        let s = tiny();
        let run = |threads| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                let r = s.render(&s.views[5]);
                (
                    r.rgb.data,
                    r.depth,
                    r.normal,
                    s.sfm().points.len(),
                    s.dense_points().len(),
                )
            })
        };
        assert_eq!(run(1), run(3));
    }

    /// The crop cuts nothing the GT has, and does cut the ground beyond it.
    #[test]
    fn the_evaluation_crop_holds_every_gt_point() {
        let s = tiny();
        let crop = s.eval_crop();
        let points = s.dense_points();
        assert!(!points.is_empty());
        assert!(points.iter().all(|p| crop.contains(&p.position.to_array())));
        let (_, hi) = s.sample_area();
        assert!(!crop.contains(&[hi.x + 1.0, 0.0, 0.0]));
        assert!(crop.contains(&[0.0, 0.0, s.scene.bounds.max.z + 10.0]));
    }

    /// Known answer: where a pixel-centre ray reaches the ground plane, the
    /// stored depth is the analytic z-depth `−C_z / d_z` of that ray.
    #[test]
    fn ground_depth_matches_the_analytic_plane_hit() {
        let s = tiny();
        let view = &s.views[0];
        let cam = &view.camera;
        let r = s.render(view);
        let r_cw = cam.pose.rotation().transpose();
        let c = cam.pose.center();
        let mut checked = 0;
        let (w, h) = (r.rgb.width, r.rgb.height);
        for y in 0..h {
            for x in 0..w {
                let dir = r_cw * cam.ray_camera(x as f64 + 0.5, y as f64 + 0.5);
                let ray = primitives::Ray { origin: c, dir };
                let hit = s.scene.intersect(&ray, 0.0, f64::INFINITY).unwrap();
                if hit.prim != s.scene.ground {
                    continue;
                }
                let expect = -c.z / dir.z;
                let got = r.depth[y * w + x] as f64;
                assert!(
                    (got - expect).abs() < 1e-5 * expect,
                    "({x},{y}): {got} vs {expect}"
                );
                let n = &r.normal[3 * (y * w + x)..3 * (y * w + x) + 3];
                let n_cam = cam.pose.rotation() * glam::DVec3::Z;
                assert!(
                    (glam::DVec3::new(n[0] as f64, n[1] as f64, n[2] as f64) - n_cam).length()
                        < 1e-6
                );
                checked += 1;
            }
        }
        assert!(checked > w * h / 10, "only {checked} ground pixels");
    }
}
