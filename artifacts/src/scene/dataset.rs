//! Dataset layouts (one adapter per `dataset.kind`) and train/test split
//! rules. An adapter only finds folders and files; reading and checking
//! them is the importer's job.
//!
//! * `colmap`: `<root>/images`, `<root>/sparse[/N]`;
//! * `mill19`, `urbanscene3d` (as CityGaussian prepares them, and the
//!   synthetic city): `<root>/{train,val}/{images,sparse[/N]}`, val is the
//!   test split;
//! * `gauu` (GauU-Scene): `<root>/images` or `<root>/images_<factor>`,
//!   `<root>/sparse[/N]`, a LiDAR `.ply` and optionally `transform.txt`.
//!
//! Any layout may also hold `gt/` (the synthetic city's exact geometry)
//! and `priors/` (monocular priors), which are passed on.

use std::path::{Path, PathBuf};

use super::{SceneError, Split};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DatasetKind {
    Colmap,
    Mill19,
    UrbanScene3d,
    Gauu,
}

impl DatasetKind {
    pub const NAMES: [&'static str; 4] = ["colmap", "mill19", "urbanscene3d", "gauu"];

    pub fn parse(s: &str) -> Result<DatasetKind, SceneError> {
        match s {
            "colmap" => Ok(DatasetKind::Colmap),
            "mill19" => Ok(DatasetKind::Mill19),
            "urbanscene3d" => Ok(DatasetKind::UrbanScene3d),
            "gauu" => Ok(DatasetKind::Gauu),
            "images" => Err(SceneError::Invalid(
                "dataset kind 'images' is a folder of photos, which the sfm stage turns into a colmap dataset first (the default pipeline.yaml does, through dataset.convert; by hand: `urbangs sfm --images DIR --out DATASET`, then import DATASET as kind colmap)".into(),
            )),
            other => Err(SceneError::Invalid(format!(
                "unknown dataset kind '{other}'; supported kinds: {}",
                DatasetKind::NAMES.join(", ")
            ))),
        }
    }

    pub fn name(self) -> &'static str {
        DatasetKind::NAMES[self as usize]
    }

    /// The layout this kind expects, for error messages.
    pub fn expected_layout(self) -> &'static str {
        match self {
            DatasetKind::Colmap => {
                "<root>/images/* and <root>/sparse/0/{cameras,images,points3D}.{bin,txt}"
            }
            DatasetKind::Mill19 | DatasetKind::UrbanScene3d => {
                "<root>/train/{images,sparse/0} and <root>/val/{images,sparse/0}"
            }
            DatasetKind::Gauu => {
                "<root>/images (or images_<factor>), <root>/sparse/0, a LiDAR <root>/*.ply and optionally <root>/transform.txt"
            }
        }
    }
}

/// One COLMAP model with its images.
#[derive(Clone, Debug, PartialEq)]
pub struct Part {
    /// The `sparse` folder (the model inside is chosen by `colmap::select`).
    pub sparse: PathBuf,
    pub images: PathBuf,
    /// `Some` where the layout fixes the split (Mill-19's `val/`).
    pub split: Option<Split>,
}

#[derive(Clone, Debug, PartialEq)]
pub enum GtSource {
    /// The synthetic city's `gt/` folder.
    Synthetic { dir: PathBuf },
    /// A LiDAR point cloud and the optional 4×4 `transform.txt` into the COLMAP frame.
    Lidar {
        ply: PathBuf,
        transform: Option<PathBuf>,
    },
}

#[derive(Clone, Debug, PartialEq)]
pub struct Layout {
    pub kind: DatasetKind,
    pub root: PathBuf,
    pub parts: Vec<Part>,
    pub gt: Option<GtSource>,
    pub priors: Option<PathBuf>,
}

/// Optional overrides of what the adapters look for.
#[derive(Clone, Debug, Default)]
pub struct LayoutOptions {
    /// Images folder name (`images_4`), instead of the layout's default.
    pub images: Option<String>,
    /// GT LiDAR `.ply` (GauU-Scene), instead of searching the root.
    pub gt_ply: Option<PathBuf>,
}

fn missing(kind: DatasetKind, path: &Path, what: &str) -> SceneError {
    SceneError::Invalid(format!(
        "{}: {what} not found; a '{}' dataset is laid out as {}",
        path.display(),
        kind.name(),
        kind.expected_layout()
    ))
}

fn part(
    kind: DatasetKind,
    dir: &Path,
    images: &str,
    split: Option<Split>,
) -> Result<Part, SceneError> {
    let (sparse, imgs) = (dir.join("sparse"), dir.join(images));
    if !sparse.is_dir() {
        return Err(missing(kind, &sparse, "the COLMAP sparse folder"));
    }
    if !imgs.is_dir() {
        return Err(missing(kind, &imgs, "the images folder"));
    }
    Ok(Part {
        sparse,
        images: imgs,
        split,
    })
}

/// `images`, or else the only `images_*` folder (GauU-Scene ships
/// pre-downsampled images this way).
fn gauu_images(root: &Path) -> Result<String, SceneError> {
    if root.join("images").is_dir() {
        return Ok("images".into());
    }
    let mut found: Vec<String> = std::fs::read_dir(root)
        .map_err(|e| SceneError::io(root, e))?
        .filter_map(|e| e.ok())
        .filter(|e| e.path().is_dir())
        .filter_map(|e| e.file_name().to_str().map(str::to_owned))
        .filter(|n| n.starts_with("images_"))
        .collect();
    found.sort();
    match found.len() {
        1 => Ok(found.remove(0)),
        0 => Err(missing(
            DatasetKind::Gauu,
            &root.join("images"),
            "the images folder",
        )),
        _ => Err(SceneError::Invalid(format!(
            "{}: several image folders ({}); choose one with the 'images' parameter",
            root.display(),
            found.join(", ")
        ))),
    }
}

fn find_lidar(root: &Path) -> Result<PathBuf, SceneError> {
    let mut plys: Vec<PathBuf> = std::fs::read_dir(root)
        .map_err(|e| SceneError::io(root, e))?
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| p.is_file() && p.extension().is_some_and(|x| x.eq_ignore_ascii_case("ply")))
        .collect();
    plys.sort();
    match plys.len() {
        1 => Ok(plys.remove(0)),
        0 => Err(missing(
            DatasetKind::Gauu,
            root,
            "the ground-truth LiDAR point cloud (*.ply)",
        )),
        _ => Err(SceneError::Invalid(format!(
            "{}: several .ply files ({}); name the LiDAR cloud with the 'gt_ply' parameter",
            root.display(),
            plys.iter()
                .map(|p| p
                    .file_name()
                    .unwrap_or_default()
                    .to_string_lossy()
                    .into_owned())
                .collect::<Vec<_>>()
                .join(", ")
        ))),
    }
}

/// Finds the folders of a `kind` dataset at `root`.
pub fn resolve_layout(
    kind: DatasetKind,
    root: &Path,
    opts: &LayoutOptions,
) -> Result<Layout, SceneError> {
    if !root.is_dir() {
        return Err(missing(kind, root, "the dataset folder"));
    }
    let images = opts.images.clone();
    let (parts, mut gt) = match kind {
        DatasetKind::Colmap => {
            let im = images.unwrap_or_else(|| "images".into());
            (vec![part(kind, root, &im, None)?], None)
        }
        DatasetKind::Mill19 | DatasetKind::UrbanScene3d => {
            let im = images.unwrap_or_else(|| "images".into());
            let (train, val) = (root.join("train"), root.join("val"));
            for d in [&train, &val] {
                if !d.is_dir() {
                    return Err(missing(kind, d, "the folder"));
                }
            }
            (
                vec![
                    part(kind, &train, &im, Some(Split::Train))?,
                    part(kind, &val, &im, Some(Split::Test))?,
                ],
                None,
            )
        }
        DatasetKind::Gauu => {
            let im = match images {
                Some(i) => i,
                None => gauu_images(root)?,
            };
            let ply = match &opts.gt_ply {
                Some(p) if p.is_file() => p.clone(),
                Some(p) => return Err(SceneError::file(p, "the 'gt_ply' file does not exist")),
                None => find_lidar(root)?,
            };
            let t = root.join("transform.txt");
            let gt = GtSource::Lidar {
                ply,
                transform: t.is_file().then_some(t),
            };
            (vec![part(kind, root, &im, None)?], Some(gt))
        }
    };
    let gt_dir = root.join("gt");
    if gt.is_none() && gt_dir.is_dir() {
        gt = Some(GtSource::Synthetic { dir: gt_dir });
    }
    let priors = root.join("priors");
    Ok(Layout {
        kind,
        root: root.to_owned(),
        parts,
        gt,
        priors: priors.is_dir().then_some(priors),
    })
}

/// How views without a layout-given split are split.
#[derive(Clone, Debug, PartialEq)]
pub enum SplitRule {
    /// LLFF / 3DGS: sort by name, every `hold`-th (from index 0) is test.
    Llff { hold: usize },
    /// CityGaussian's `eval_ratio`: sorted by COLMAP id,
    /// `step = N / ceil(ratio·N)`, index `i % step == 0` is test.
    Ratio { ratio: f64 },
    /// Test images named in a file, one per line (`#` comments).
    List { file: PathBuf },
    /// Everything is train.
    None,
}

impl SplitRule {
    /// Test membership of each `(colmap_id, name)` view, in input order.
    pub fn assign(&self, views: &[(u32, &str)]) -> Result<Vec<Split>, SceneError> {
        let n = views.len();
        let mut out = vec![Split::Train; n];
        let order = |by_name: bool| {
            let mut idx: Vec<usize> = (0..n).collect();
            if by_name {
                idx.sort_by(|&a, &b| views[a].1.cmp(views[b].1));
            } else {
                idx.sort_by_key(|&a| views[a].0);
            }
            idx
        };
        match self {
            SplitRule::Llff { hold } => {
                if *hold == 0 {
                    return Err(SceneError::Invalid("llffhold must be at least 1".into()));
                }
                for (rank, &i) in order(true).iter().enumerate() {
                    if rank % hold == 0 {
                        out[i] = Split::Test;
                    }
                }
            }
            SplitRule::Ratio { ratio } => {
                if !(*ratio > 0.0 && *ratio <= 1.0) {
                    return Err(SceneError::Invalid(format!(
                        "eval_ratio must be in (0, 1], got {ratio}"
                    )));
                }
                let n_test = (ratio * n as f64).ceil() as usize;
                let step = (n / n_test.max(1)).max(1);
                for (rank, &i) in order(false).iter().enumerate() {
                    if rank % step == 0 {
                        out[i] = Split::Test;
                    }
                }
            }
            SplitRule::List { file } => {
                let text = std::fs::read_to_string(file).map_err(|e| SceneError::io(file, e))?;
                let mut unknown = Vec::new();
                for (line, l) in text.lines().enumerate() {
                    let name = l.trim();
                    if name.is_empty() || name.starts_with('#') {
                        continue;
                    }
                    match views.iter().position(|v| v.1 == name) {
                        Some(i) => out[i] = Split::Test,
                        None => unknown.push(format!("line {}: '{name}'", line + 1)),
                    }
                }
                if !unknown.is_empty() {
                    return Err(SceneError::file(
                        file,
                        format!(
                            "{} test image(s) are not in the model: {}",
                            unknown.len(),
                            first_few(&unknown)
                        ),
                    ));
                }
            }
            SplitRule::None => {}
        }
        Ok(out)
    }
}

/// The first five items and how many more, for error messages.
pub(crate) fn first_few(items: &[String]) -> String {
    let shown: Vec<&str> = items.iter().take(5).map(String::as_str).collect();
    if items.len() > 5 {
        format!("{} and {} more", shown.join(", "), items.len() - 5)
    } else {
        shown.join(", ")
    }
}

/// Reads a 4×4 row-major matrix (16 numbers, whitespace or comma separated).
pub fn read_transform(path: &Path) -> Result<[[f64; 4]; 4], SceneError> {
    let text = std::fs::read_to_string(path).map_err(|e| SceneError::io(path, e))?;
    let mut vals = Vec::with_capacity(16);
    for (line, l) in text.lines().enumerate() {
        let l = l.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        for tok in l
            .split(|c: char| c.is_whitespace() || c == ',')
            .filter(|t| !t.is_empty())
        {
            let v: f64 = tok.parse().map_err(|_| {
                SceneError::file(path, format!("line {}: '{tok}' is not a number", line + 1))
            })?;
            if !v.is_finite() {
                return Err(SceneError::file(
                    path,
                    format!("line {}: '{tok}' is not finite", line + 1),
                ));
            }
            vals.push(v);
        }
    }
    if vals.len() != 16 {
        return Err(SceneError::file(
            path,
            format!("expected a 4x4 matrix (16 numbers), found {}", vals.len()),
        ));
    }
    Ok(std::array::from_fn(|r| {
        std::array::from_fn(|c| vals[4 * r + c])
    }))
}
