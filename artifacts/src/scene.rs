//! The `scene` artifact: everything later stages need from a dataset, so
//! none of them touches COLMAP files or full-size images again.
//!
//! ```text
//! manifest.json          kind "scene", schema SCHEMA_VERSION
//! scene.json             SceneInfo: views (name, split, pinhole camera at the
//!                        stored resolution, image/mask files), bounds, up
//!                        axis, ground plane, GT geometry, warnings
//! images/00000.png ...   undistorted, resized RGB8 images, one per view
//! masks/00000.png ...    optional masks (8-bit grey, white = keep)
//! points_xyz.npy         f32 [N,3]  sparse points (COLMAP frame)
//! points_rgb.npy         u8  [N,3]
//! points_error.npy       f32 [N]    COLMAP's mean reprojection error
//! points_track_len.npy   u32 [N]
//! obs_offsets.npy        u64 [V+1]  per-view ranges into the two below
//! obs_point.npy          u32 [M]    point index of each observation
//! obs_xy.npy             f32 [M,2]  its undistorted pixel in the stored image
//! gt/...                 ground-truth geometry, when the dataset has some
//! ```
//!
//! The building of a scene from a dataset lives in [`import`] (with the
//! layouts in [`dataset`] and the geometry summaries in [`bounds`]).

pub mod arrays;
pub mod bounds;
pub mod dataset;
pub mod import;

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use urbangs_engine::camera::Camera;
use urbangs_engine::image::ImageF32;
use urbangs_engine::metrics::geometry::CropVolume;

use crate::colmap::ColmapError;
use crate::manifest::{Manifest, ManifestError};
use crate::npy::NpyError;
use crate::ply_mesh::{PlyMeshError, read_ply_points};

pub const KIND: &str = "scene";
pub const SCHEMA_VERSION: u32 = 2;
pub const INFO_FILE: &str = "scene.json";

#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    #[error(transparent)]
    Colmap(#[from] ColmapError),
    #[error(transparent)]
    Manifest(#[from] ManifestError),
    #[error(transparent)]
    Npy(#[from] NpyError),
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: {msg}", path.display())]
    File { path: PathBuf, msg: String },
    /// Input that is wrong as a whole (the message names what and where).
    #[error("{0}")]
    Invalid(String),
}

impl SceneError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> SceneError {
        SceneError::Io {
            path: path.to_owned(),
            source,
        }
    }

    pub(crate) fn file(path: &Path, msg: impl Into<String>) -> SceneError {
        SceneError::File {
            path: path.to_owned(),
            msg: msg.into(),
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    Train,
    Test,
}

/// One registered image.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct View {
    /// The image's name in the COLMAP model (a path relative to its images folder).
    pub name: String,
    /// Its COLMAP image id (in the model it came from).
    pub colmap_id: u32,
    pub split: Split,
    /// Pinhole camera at the stored resolution (undistorted if the source was not).
    pub camera: Camera,
    /// Stored image, relative to the artifact.
    pub image: String,
    pub mask: Option<String>,
    /// Size of the image file in the dataset (before undistortion/resizing).
    pub source_size: [u32; 2],
    /// Ground-truth z-depth and camera-frame normal maps (`.npy`, at the
    /// dataset's resolution), relative to the artifact.
    pub gt_depth: Option<String>,
    pub gt_normal: Option<String>,
}

impl View {
    /// The file stem of the image name (`a/b/DSC_0001.JPG` → `DSC_0001`),
    /// which is how per-view priors and GT maps are named.
    pub fn stem(&self) -> &str {
        let file = self.name.rsplit('/').next().unwrap_or(&self.name);
        file.rsplit_once('.').map_or(file, |(s, _)| s)
    }
}

/// Axis-aligned bounds.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Aabb {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

impl Aabb {
    pub fn center(&self) -> [f64; 3] {
        std::array::from_fn(|i| 0.5 * (self.min[i] + self.max[i]))
    }

    pub fn extent(&self) -> [f64; 3] {
        std::array::from_fn(|i| self.max[i] - self.min[i])
    }
}

/// The plane `normal · x = offset` (unit normal pointing up).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Plane {
    pub normal: [f64; 3],
    pub offset: f64,
    /// Fraction of sparse points within the fitting tolerance of the plane.
    pub inlier_fraction: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneBounds {
    pub cameras: Aabb,
    /// 1st–99th percentile box of the sparse points, per axis (`None`
    /// without points).
    pub points: Option<Aabb>,
    /// Centre and radius of the camera centres (3DGS' "cameras extent").
    pub camera_center: [f64; 3],
    pub camera_radius: f64,
}

/// Ground-truth geometry carried for the metrics stage. Files are copied (or
/// hard-linked) into the artifact's `gt/`, so it stays self-contained and
/// its manifest hashes cover them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GtGeometry {
    /// `"lidar"` (GauU-Scene) or `"synthetic"` (the synthetic city).
    pub source: String,
    /// Dense GT point cloud (`.ply`), relative to the artifact.
    pub points: Option<String>,
    /// GT mesh (`.ply`), relative to the artifact.
    pub mesh: Option<String>,
    /// Extra metadata file (the synthetic city's `gt/scene.json`).
    pub meta: Option<String>,
    /// Row-major 4×4 mapping GT coordinates into the COLMAP frame.
    pub transform: [[f64; 4]; 4],
    /// The region the geometry is scored in, in the scene's frame, when the
    /// dataset defines one (the synthetic city: its GT's extent; see
    /// `urbangs_engine::synth::Synth::eval_crop`). The metrics stage crops
    /// to it unless told otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub crop: Option<CropVolume>,
}

/// GT points in the scene's frame, the file they came from and its
/// [`GtGeometry::source`].
pub struct GtPoints {
    pub path: PathBuf,
    pub source: String,
    pub points: Vec<[f64; 3]>,
}

impl GtGeometry {
    /// A point of the GT files (`points`, `mesh`) in the scene's frame.
    pub fn to_scene(&self, q: &[f64; 3]) -> [f64; 3] {
        let t = &self.transform;
        let row = |r: &[f64; 4]| r[0] * q[0] + r[1] * q[1] + r[2] * q[2] + r[3];
        let w = row(&t[3]);
        [row(&t[0]) / w, row(&t[1]) / w, row(&t[2]) / w]
    }
}

/// Where the scene came from, in terms that do not depend on where the
/// dataset sits on this machine (so two imports of the same data are the
/// same artifact); the absolute folder is in [`SOURCE_FILE`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DatasetInfo {
    pub kind: String,
    /// A human label: the generator and its params for a synthetic dataset,
    /// else the dataset folder's name.
    pub label: String,
    /// The COLMAP model folders used (relative to the dataset) and why each
    /// was chosen.
    pub models: Vec<String>,
    /// Monocular priors shipped with the dataset, relative to the dataset
    /// folder (`priors`), if any.
    pub priors_dir: Option<String>,
}

/// `source.json`: the absolute dataset folder the scene was imported from.
/// Provenance for a hand-run `align-priors` that looks for the dataset's
/// priors; volatile (not part of the content hash), since the same dataset
/// in another place is the same scene.
pub const SOURCE_FILE: &str = "source.json";

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneSource {
    pub root: PathBuf,
}

/// `scene.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneInfo {
    pub dataset: DatasetInfo,
    pub views: Vec<View>,
    pub num_points: usize,
    pub num_observations: usize,
    pub bounds: SceneBounds,
    /// Estimated world up direction (unit).
    pub up: [f64; 3],
    pub ground: Option<Plane>,
    pub gt: Option<GtGeometry>,
    /// Everything the importer repaired or found suspicious.
    pub warnings: Vec<String>,
}

/// Sparse points, structure of arrays.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SparsePoints {
    pub xyz: Vec<[f32; 3]>,
    pub rgb: Vec<[u8; 3]>,
    pub error: Vec<f32>,
    pub track_len: Vec<u32>,
}

impl SparsePoints {
    pub fn len(&self) -> usize {
        self.xyz.len()
    }

    pub fn is_empty(&self) -> bool {
        self.xyz.is_empty()
    }
}

/// Per-view 2D/3D correspondences in compressed-row form: the observations
/// of view `v` are `offsets[v]..offsets[v+1]`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Correspondences {
    pub offsets: Vec<u64>,
    pub point: Vec<u32>,
    pub xy: Vec<[f32; 2]>,
}

impl Correspondences {
    /// Point indices and undistorted pixels observed in view `v`.
    pub fn of_view(&self, v: usize) -> (&[u32], &[[f32; 2]]) {
        let (a, b) = (self.offsets[v] as usize, self.offsets[v + 1] as usize);
        (&self.point[a..b], &self.xy[a..b])
    }

    pub fn len(&self) -> usize {
        self.point.len()
    }

    pub fn is_empty(&self) -> bool {
        self.point.is_empty()
    }
}

/// A scene artifact in memory (images stay on disk; see [`Scene::load_image`]).
#[derive(Clone, Debug)]
pub struct Scene {
    pub dir: PathBuf,
    pub info: SceneInfo,
    /// Where the dataset was on the importing machine, if recorded.
    pub source: Option<SceneSource>,
    pub points: SparsePoints,
    pub obs: Correspondences,
}

impl Scene {
    /// Reads a scene artifact, refusing other kinds and schema versions.
    pub fn read(dir: &Path) -> Result<Scene, SceneError> {
        Manifest::read_expecting(dir, KIND, SCHEMA_VERSION)?;
        Scene::read_unchecked(dir)
    }

    /// Reads the files without the manifest (for an artifact still being written).
    pub fn read_unchecked(dir: &Path) -> Result<Scene, SceneError> {
        let path = dir.join(INFO_FILE);
        let text = std::fs::read_to_string(&path).map_err(|e| SceneError::io(&path, e))?;
        let info: SceneInfo = serde_json::from_str(&text)
            .map_err(|e| SceneError::file(&path, format!("not a valid scene description: {e}")))?;
        let points = arrays::read_points(dir)?;
        let obs = arrays::read_correspondences(dir)?;
        let consistent = points.len() == info.num_points
            && obs.offsets.len() == info.views.len() + 1
            && obs.len() == info.num_observations
            && obs.point.iter().all(|&p| (p as usize) < points.len());
        if !consistent {
            return Err(SceneError::file(
                dir,
                "scene.json and the point/observation arrays disagree; rerun the import stage",
            ));
        }
        let source = std::fs::read_to_string(dir.join(SOURCE_FILE))
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok());
        Ok(Scene {
            dir: dir.to_owned(),
            info,
            source,
            points,
            obs,
        })
    }

    /// The dataset's own priors folder on this machine, if the dataset
    /// shipped one and its folder is known.
    pub fn dataset_priors_dir(&self) -> Option<PathBuf> {
        let rel = self.info.dataset.priors_dir.as_ref()?;
        Some(self.source.as_ref()?.root.join(rel))
    }

    /// Writes `scene.json` and the arrays into `dir` (images and GT files
    /// are written by the importer beforehand).
    pub fn write(&self, dir: &Path) -> Result<(), SceneError> {
        let path = dir.join(INFO_FILE);
        let text = serde_json::to_string_pretty(&self.info).expect("scene info serialises");
        std::fs::write(&path, text).map_err(|e| SceneError::io(&path, e))?;
        if let Some(source) = &self.source {
            let path = dir.join(SOURCE_FILE);
            let text = serde_json::to_string_pretty(source).expect("scene source serialises");
            std::fs::write(&path, text).map_err(|e| SceneError::io(&path, e))?;
        }
        arrays::write_points(dir, &self.points)?;
        arrays::write_correspondences(dir, &self.obs)
    }

    pub fn views(&self) -> &[View] {
        &self.info.views
    }

    /// Indices of the views in `split`.
    pub fn split_indices(&self, split: Split) -> Vec<usize> {
        (0..self.info.views.len())
            .filter(|&i| self.info.views[i].split == split)
            .collect()
    }

    /// Indices of the test views; an error when there are none (nothing to
    /// evaluate on).
    pub fn test_indices(&self) -> Result<Vec<usize>, SceneError> {
        let test = self.split_indices(Split::Test);
        if test.is_empty() {
            return Err(SceneError::Invalid(format!(
                "scene {} has no test views; re-import it with a test split (llffhold or a split file)",
                self.dir.display()
            )));
        }
        Ok(test)
    }

    /// The stored image of view `v` as RGB `f32` in `[0, 1]` (the 8-bit
    /// values divided by 255, as 3DGS trains on them).
    pub fn load_image(&self, v: usize) -> Result<ImageF32, SceneError> {
        let path = self.dir.join(&self.info.views[v].image);
        let img = image::open(&path)
            .map_err(|e| SceneError::file(&path, format!("cannot decode: {e}")))?
            .into_rgb8();
        Ok(to_f32(img.width(), img.height(), 3, img.as_raw()))
    }

    /// The GT point cloud in the scene's frame, if the scene carries one.
    pub fn load_gt_points(&self) -> Result<Option<GtPoints>, PlyMeshError> {
        let Some((gt, rel)) = self
            .info
            .gt
            .as_ref()
            .and_then(|g| Some((g, g.points.as_ref()?)))
        else {
            return Ok(None);
        };
        let path = self.dir.join(rel);
        let points = read_ply_points(&path)?
            .iter()
            .map(|q| gt.to_scene(q))
            .collect();
        Ok(Some(GtPoints {
            path,
            source: gt.source.clone(),
            points,
        }))
    }

    /// The GT z-depth of view `v` (one channel, 0 = no surface) when the
    /// scene carries one of `width × height`.
    pub fn load_gt_depth(
        &self,
        v: usize,
        width: usize,
        height: usize,
    ) -> Result<Option<ImageF32>, SceneError> {
        let Some(rel) = &self.info.views[v].gt_depth else {
            return Ok(None);
        };
        let a = crate::npy::read_f32(&self.dir.join(rel))?;
        let fits = a.data.len() == width * height
            && a.shape.first() == Some(&height)
            && a.shape.get(1) == Some(&width);
        Ok(fits.then(|| ImageF32::from_vec(width, height, 1, a.data)))
    }

    /// The stored mask of view `v` (one channel, 1 = keep), if it has one.
    pub fn load_mask(&self, v: usize) -> Result<Option<ImageF32>, SceneError> {
        let Some(rel) = &self.info.views[v].mask else {
            return Ok(None);
        };
        let path = self.dir.join(rel);
        let img = image::open(&path)
            .map_err(|e| SceneError::file(&path, format!("cannot decode: {e}")))?
            .into_luma8();
        Ok(Some(to_f32(img.width(), img.height(), 1, img.as_raw())))
    }
}

pub(crate) fn to_f32(w: u32, h: u32, c: usize, bytes: &[u8]) -> ImageF32 {
    let data = bytes.iter().map(|&b| b as f32 / 255.0).collect();
    ImageF32::from_vec(w as usize, h as usize, c, data)
}
