//! Structure from motion: a folder of photos → a COLMAP dataset, by
//! driving the COLMAP command-line program (CPU SIFT by default).
//!
//! ```text
//! OUT/images/...          the photos, copied (sub-folders kept)
//! OUT/sparse/0/*.bin      the model with the most registered images
//! OUT/sfm.json            SfmSummary: counts, errors, left-out photos, other models
//! WORK/database.db        COLMAP's features and matches
//! WORK/sparse/N/          every model the mapper built
//! ```
//!
//! [`run_sfm`] runs `feature_extractor`, one matcher (exhaustive,
//! sequential or spatial) and `mapper`. The photos are copied first so the
//! dataset is self-contained, and COLMAP reads them from the copy through
//! an image list, so only the photos [`photos`] found are used. COLMAP's
//! output is passed to the stage log line by line and its progress lines
//! become progress events ([`log`]). Errors say what to change: no
//! COLMAP, too few photos, nothing registered, too small a share
//! registered (naming the photos left out).
//!
//! Our options map onto COLMAP's by name (`max_image_size` is
//! `SiftExtraction.max_image_size`, ...); [`SfmOptions::extra`] passes
//! any other COLMAP option, `Section.name=value`, to the command that
//! takes its section.

pub mod colmap_cli;
pub mod log;
pub mod photos;
pub mod summary;

use std::path::{Path, PathBuf};
use std::time::Instant;

use colmap_cli::{Colmap, ColmapCommand};
use log::LogEvent;
use summary::{OtherModel, SfmSummary, SfmTimings};

use crate::colmap::{CameraModel, ColmapError, binary, detect_format, select};
use crate::protocol::EventSink;

/// The artifact is a dataset (`import` reads it as `kind: colmap`).
pub const KIND: &str = "dataset";
pub const SCHEMA_VERSION: u32 = 1;
pub const IMAGES_DIR: &str = "images";
pub const MODEL_DIR: &str = "sparse/0";
const MODEL_FILES: [&str; 3] = ["cameras.bin", "images.bin", "points3D.bin"];
const DATABASE: &str = "database.db";
const IMAGE_LIST: &str = "image_list.txt";
const WORK_SPARSE: &str = "sparse";
/// Fewest photos a reconstruction can start from.
pub const MIN_PHOTOS: usize = 3;
/// Left-out photos named in full in an error message; the rest are counted.
const NAMES_SHOWN: usize = 20;
/// Runs of a COLMAP command that deadlocked, before giving up.
const ATTEMPTS: usize = 3;

#[derive(Debug, thiserror::Error)]
pub enum SfmError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    Model(#[from] ColmapError),
    /// The photos or the options (the message names which).
    #[error("{0}")]
    Input(String),
    /// COLMAP is missing or one of its commands failed.
    #[error("{0}")]
    Colmap(String),
    /// COLMAP ran but the model is not good enough to use.
    #[error("{0}")]
    Reconstruction(String),
    /// A COLMAP command deadlocked and was stopped (see [`colmap_cli`]).
    #[error("{0}")]
    Stalled(String),
}

impl SfmError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> SfmError {
        SfmError::Io {
            path: path.to_owned(),
            source,
        }
    }
}

/// Which photos share a camera (intrinsics).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CameraMode {
    /// All photos: one camera took them all at one zoom.
    Single,
    /// One camera per folder of photos.
    PerFolder,
    /// Every photo its own intrinsics.
    PerImage,
}

impl CameraMode {
    pub const NAMES: [&'static str; 3] = ["single", "per_folder", "per_image"];

    pub fn parse(s: &str) -> Result<CameraMode, SfmError> {
        match s {
            "single" => Ok(CameraMode::Single),
            "per_folder" => Ok(CameraMode::PerFolder),
            "per_image" => Ok(CameraMode::PerImage),
            other => Err(SfmError::Input(format!(
                "camera '{other}': use {}",
                CameraMode::NAMES.join(", ")
            ))),
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Matcher {
    /// Spatial when every photo has GPS EXIF, else exhaustive up to
    /// `exhaustive_max_images` photos, else sequential.
    Auto,
    Exhaustive,
    Sequential,
    Spatial,
}

impl Matcher {
    pub const NAMES: [&'static str; 4] = ["auto", "exhaustive", "sequential", "spatial"];

    pub fn parse(s: &str) -> Result<Matcher, SfmError> {
        match s {
            "auto" => Ok(Matcher::Auto),
            "exhaustive" => Ok(Matcher::Exhaustive),
            "sequential" => Ok(Matcher::Sequential),
            "spatial" => Ok(Matcher::Spatial),
            other => Err(SfmError::Input(format!(
                "matcher '{other}': use {}",
                Matcher::NAMES.join(", ")
            ))),
        }
    }

    pub fn name(self) -> &'static str {
        Matcher::NAMES[self as usize]
    }

    /// The COLMAP command and its own option section.
    fn command(self) -> (&'static str, &'static str) {
        match self {
            Matcher::Auto | Matcher::Exhaustive => ("exhaustive_matcher", "ExhaustiveMatching"),
            Matcher::Sequential => ("sequential_matcher", "SequentialMatching"),
            Matcher::Spatial => ("spatial_matcher", "SpatialMatching"),
        }
    }
}

#[derive(Clone, Debug)]
pub struct SfmOptions {
    pub camera: CameraMode,
    /// `ImageReader.camera_model`.
    pub camera_model: CameraModel,
    /// `SiftExtraction.max_image_size`: photos are matched at most this
    /// size (the model keeps full-resolution pixel units).
    pub max_image_size: u32,
    /// `SiftExtraction.max_num_features`.
    pub max_num_features: u32,
    pub matcher: Matcher,
    /// `auto` matches exhaustively up to this many photos.
    pub exhaustive_max_images: usize,
    /// `SequentialMatching.overlap`: neighbours in name order each photo is matched with.
    pub sequential_overlap: usize,
    /// Refuse a model with fewer than this share of the photos.
    pub min_registered_share: f64,
    /// Further COLMAP options, `Section.name=value`, over ours.
    pub extra: Vec<String>,
    /// `num_threads` of every phase.
    pub threads: usize,
}

/// The three commands of a reconstruction.
#[derive(Clone, Debug, PartialEq)]
pub struct Commands {
    pub extract: ColmapCommand,
    pub matcher: ColmapCommand,
    pub mapper: ColmapCommand,
}

/// The command lines for `matcher` (already chosen, not `auto`), with the
/// database and models in `work` and the photos in `images`.
pub fn build_commands(
    opts: &SfmOptions,
    matcher: Matcher,
    images: &Path,
    work: &Path,
) -> Result<Commands, SfmError> {
    let db = work.join(DATABASE).display().to_string();
    let images = images.display().to_string();
    let mut extract = ColmapCommand::new("feature_extractor");
    extract
        .set("database_path", &db)
        .set("image_path", &images)
        .set("image_list_path", work.join(IMAGE_LIST).display())
        .set("ImageReader.camera_model", opts.camera_model.name())
        .set(
            "ImageReader.single_camera",
            u8::from(opts.camera == CameraMode::Single),
        )
        .set(
            "ImageReader.single_camera_per_folder",
            u8::from(opts.camera == CameraMode::PerFolder),
        )
        .set("SiftExtraction.use_gpu", 0)
        .set("SiftExtraction.max_image_size", opts.max_image_size)
        .set("SiftExtraction.max_num_features", opts.max_num_features)
        .set("SiftExtraction.num_threads", opts.threads);
    let (name, section) = matcher.command();
    let mut matching = ColmapCommand::new(name);
    matching
        .set("database_path", &db)
        .set("SiftMatching.use_gpu", 0)
        .set("SiftMatching.num_threads", opts.threads);
    if matcher == Matcher::Sequential {
        matching.set("SequentialMatching.overlap", opts.sequential_overlap);
    }
    if matcher == Matcher::Spatial {
        matching.set("SpatialMatching.is_gps", 1);
    }
    let mut mapper = ColmapCommand::new("mapper");
    mapper
        .set("database_path", &db)
        .set("image_path", &images)
        .set("output_path", work.join(WORK_SPARSE).display())
        .set("Mapper.num_threads", opts.threads);
    let mut cmds = Commands {
        extract,
        matcher: matching,
        mapper,
    };
    for option in &opts.extra {
        let (key, value) = option
            .split_once('=')
            .map(|(k, v)| (k.trim(), v.trim()))
            .filter(|(k, _)| k.contains('.'))
            .ok_or_else(|| {
                SfmError::Input(format!(
                    "COLMAP option '{option}' must be Section.name=value, e.g. Mapper.ba_refine_principal_point=1"
                ))
            })?;
        let target = match key.split('.').next().unwrap_or_default() {
            "ImageReader" | "SiftExtraction" => &mut cmds.extract,
            "SiftMatching" => &mut cmds.matcher,
            s if s == section => &mut cmds.matcher,
            "ExhaustiveMatching" | "SequentialMatching" | "SpatialMatching" => {
                return Err(SfmError::Input(format!(
                    "COLMAP option '{option}' is for another matcher; the {} matcher runs (set matcher to choose)",
                    matcher.name()
                )));
            }
            "Mapper" => &mut cmds.mapper,
            s => {
                return Err(SfmError::Input(format!(
                    "COLMAP option '{option}': section '{s}' is not one the sfm stage passes on (ImageReader, SiftExtraction, SiftMatching, {section}, Mapper)"
                )));
            }
        };
        target.set(key, value);
    }
    Ok(cmds)
}

/// What a reconstruction produced: the summary (written to the output)
/// and the wall time per phase (for the stage's timings file).
#[derive(Clone, Debug)]
pub struct SfmOutcome {
    pub summary: SfmSummary,
    pub timings: SfmTimings,
}

/// The matcher `auto` stands for here, and why.
fn choose_matcher(
    opts: &SfmOptions,
    images: &Path,
    names: &[String],
) -> Result<(Matcher, String), SfmError> {
    let n = names.len();
    match opts.matcher {
        Matcher::Auto => {
            if photos::without_gps(images, names).is_empty() {
                return Ok((Matcher::Spatial, "every photo carries GPS EXIF".into()));
            }
            if n <= opts.exhaustive_max_images {
                Ok((
                    Matcher::Exhaustive,
                    format!(
                        "{n} photos, at most exhaustive_max_images = {}",
                        opts.exhaustive_max_images
                    ),
                ))
            } else {
                Ok((
                    Matcher::Sequential,
                    format!(
                        "{n} photos, more than exhaustive_max_images = {}, and not all have GPS: each is matched with its {} neighbours in name order (right for video-like captures; set matcher=exhaustive for unordered photos)",
                        opts.exhaustive_max_images, opts.sequential_overlap
                    ),
                ))
            }
        }
        Matcher::Spatial => {
            let missing = photos::without_gps(images, names);
            if !missing.is_empty() {
                return Err(SfmError::Input(format!(
                    "matcher=spatial needs GPS EXIF in every photo; {} of {n} have none: {}",
                    missing.len(),
                    first_names(
                        &missing
                            .iter()
                            .map(|p| p.display().to_string())
                            .collect::<Vec<_>>()
                    )
                )));
            }
            Ok((Matcher::Spatial, "set by the matcher option".into()))
        }
        m => Ok((m, "set by the matcher option".into())),
    }
}

fn first_names(names: &[String]) -> String {
    let shown = names
        .iter()
        .take(NAMES_SHOWN)
        .cloned()
        .collect::<Vec<_>>()
        .join(", ");
    if names.len() > NAMES_SHOWN {
        format!("{shown} and {} more", names.len() - NAMES_SHOWN)
    } else {
        shown
    }
}

/// Refuses options that cannot work whatever the photos (COLMAP options
/// for a matcher that cannot run included).
pub fn check_options(opts: &SfmOptions) -> Result<(), SfmError> {
    if !(0.0..=1.0).contains(&opts.min_registered_share) {
        return Err(SfmError::Input(format!(
            "min_registered_share {} must lie in [0, 1]",
            opts.min_registered_share
        )));
    }
    if opts.max_image_size == 0 || opts.max_num_features == 0 {
        return Err(SfmError::Input(
            "max_image_size and max_num_features must be positive".into(),
        ));
    }
    if opts.sequential_overlap == 0 {
        return Err(SfmError::Input(
            "sequential_overlap must be at least 1".into(),
        ));
    }
    // `auto` chooses from the photos, so its options are checked against
    // every matcher it may choose.
    let candidates = match opts.matcher {
        Matcher::Auto => vec![Matcher::Exhaustive, Matcher::Sequential, Matcher::Spatial],
        m => vec![m],
    };
    let (images, work) = (Path::new("images"), Path::new("work"));
    let mut first_error = None;
    for m in candidates {
        match build_commands(opts, m, images, work) {
            Ok(_) => return Ok(()),
            Err(e) => {
                first_error.get_or_insert(e);
            }
        }
    }
    Err(first_error.expect("at least one candidate"))
}

/// Removes what an earlier attempt of this stage left in its work dir.
fn clear_work(work: &Path) -> Result<(), SfmError> {
    for f in [
        DATABASE,
        "database.db-journal",
        "database.db-wal",
        "database.db-shm",
    ] {
        let p = work.join(f);
        if p.exists() {
            std::fs::remove_file(&p).map_err(|e| SfmError::io(&p, e))?;
        }
    }
    clear_work_models(work)
}

/// An empty `WORK/sparse` for the mapper.
fn clear_work_models(work: &Path) -> Result<(), SfmError> {
    let sparse = work.join(WORK_SPARSE);
    if sparse.exists() {
        std::fs::remove_dir_all(&sparse).map_err(|e| SfmError::io(&sparse, e))?;
    }
    std::fs::create_dir_all(&sparse).map_err(|e| SfmError::io(&sparse, e))
}

/// The mapper's models, `(registered images, N, dir)`, most images first
/// (ties: the lowest N).
fn mapper_models(sparse: &Path) -> Result<Vec<(usize, u64, PathBuf)>, SfmError> {
    let mut models = Vec::new();
    for entry in std::fs::read_dir(sparse).map_err(|e| SfmError::io(sparse, e))? {
        let entry = entry.map_err(|e| SfmError::io(sparse, e))?;
        let Some(n) = entry
            .file_name()
            .to_str()
            .and_then(|s| s.parse::<u64>().ok())
        else {
            continue;
        };
        let dir = entry.path();
        if detect_format(&dir).is_ok() {
            models.push((select::count_registered_images(&dir)?, n, dir));
        }
    }
    models.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(&b.1)));
    Ok(models)
}

/// The matcher (and why) and the commands for the photos `names` of
/// `photos_dir`, to be copied into `out`.
fn plan(
    opts: &SfmOptions,
    photos_dir: &Path,
    names: &[String],
    out: &Path,
    work: &Path,
) -> Result<(Matcher, String, Commands), SfmError> {
    let (matcher, why) = choose_matcher(opts, photos_dir, names)?;
    let cmds = build_commands(opts, matcher, &out.join(IMAGES_DIR), work)?;
    Ok((matcher, why, cmds))
}

/// Runs one COLMAP command, its output to the stage log and its progress
/// lines to `events` (`photos`: the mapper's total).
fn run_phase(
    colmap: &Colmap,
    cmd: &ColmapCommand,
    photos: u64,
    events: &EventSink,
) -> Result<(), SfmError> {
    colmap.run(cmd, &mut |line| {
        eprintln!("{line}");
        let Some(e) = log::parse_line(line) else {
            return;
        };
        let (done, total, msg) = match e {
            LogEvent::Extracted { done, total } => (done, total, "features: photos done"),
            LogEvent::MatchedBlock { done, total } => {
                (done, total, "matching: blocks of photo pairs done")
            }
            LogEvent::MatchedImage { done, total } => (done, total, "matching: photos done"),
            LogEvent::Initialized => (2, photos, "mapping: photos registered"),
            LogEvent::Registered { registered } => {
                (registered, photos, "mapping: photos registered")
            }
        };
        events.progress(done, total, msg, &[]);
    })
}

/// Runs the whole reconstruction (see the module doc).
pub fn run_sfm(
    photos_dir: &Path,
    out: &Path,
    work: &Path,
    opts: &SfmOptions,
    events: &EventSink,
) -> Result<SfmOutcome, SfmError> {
    check_options(opts)?;
    let names = photos::find_photos(photos_dir)?;
    if names.len() < MIN_PHOTOS {
        return Err(SfmError::Input(format!(
            "{}: {} photo(s) found ({}); structure from motion needs at least {MIN_PHOTOS} overlapping photos",
            photos_dir.display(),
            names.len(),
            photos::PHOTO_EXTENSIONS.join(", ")
        )));
    }
    // Everything that can refuse the options runs before COLMAP is looked
    // for or anything is copied.
    let (matcher, why, cmds) = plan(opts, photos_dir, &names, out, work)?;
    let colmap = Colmap::locate()?;
    events.info(format!(
        "{} photos in {}; {}",
        names.len(),
        photos_dir.display(),
        colmap.version
    ));
    events.info(format!("matcher: {} ({why})", matcher.name()));
    photos::copy_photos(photos_dir, &names, &out.join(IMAGES_DIR))?;

    clear_work(work)?;
    let list = work.join(IMAGE_LIST);
    std::fs::write(&list, names.join("\n") + "\n").map_err(|e| SfmError::io(&list, e))?;

    let total = names.len() as u64;
    let mut timings = SfmTimings::default();
    let phases = [
        (&cmds.extract, &mut timings.feature_extraction_s),
        (&cmds.matcher, &mut timings.matching_s),
        (&cmds.mapper, &mut timings.mapping_s),
    ];
    for (cmd, seconds) in phases {
        events.info(format!("running {}", cmd.display()));
        let start = Instant::now();
        let mut attempt = 1;
        let ran = loop {
            match run_phase(&colmap, cmd, total, events) {
                Err(SfmError::Stalled(msg)) if attempt < ATTEMPTS => {
                    attempt += 1;
                    events.warn(format!(
                        "{msg}\nrunning it again (attempt {attempt} of {ATTEMPTS}); COLMAP keeps what the database already holds"
                    ));
                    if cmd.subcommand == "mapper" {
                        clear_work_models(work)?;
                    }
                }
                r => break r,
            }
        };
        *seconds = start.elapsed().as_secs_f64();
        match ran {
            // The mapper exits non-zero when it builds no model at all.
            Err(SfmError::Colmap(msg)) if cmd.subcommand == "mapper" => {
                return Err(nothing_registered(names.len(), &msg));
            }
            r => r?,
        }
        events.info(format!("colmap {} took {:.1} s", cmd.subcommand, *seconds));
    }

    let kept = keep_largest(
        &work.join(WORK_SPARSE),
        &names,
        &colmap.version,
        matcher,
        opts.min_registered_share,
    )?;
    let summary = kept.summary;
    if !summary.left_out.is_empty() {
        events.warn(format!(
            "{} of {} photos are not in the model: {}",
            summary.left_out.len(),
            names.len(),
            first_names(&summary.left_out)
        ));
    }
    if !summary.other_models.is_empty() {
        events.warn(format!(
            "COLMAP built {} models; kept the largest ({} photos), the others are listed in {}",
            summary.other_models.len() + 1,
            summary.images_registered,
            summary::SUMMARY_FILE
        ));
    }
    let model_dir = out.join(MODEL_DIR);
    std::fs::create_dir_all(&model_dir).map_err(|e| SfmError::io(&model_dir, e))?;
    for f in MODEL_FILES {
        let from = kept.dir.join(f);
        std::fs::copy(&from, model_dir.join(f)).map_err(|e| SfmError::io(&from, e))?;
    }
    summary.write(out)?;
    Ok(SfmOutcome { summary, timings })
}

fn nothing_registered(photos: usize, colmap_said: &str) -> SfmError {
    SfmError::Reconstruction(format!(
        "COLMAP registered no photo: no pair of the {photos} photos could start a model (too little overlap or texture, or photos too small). Overlapping photos of a textured scene, a larger max_image_size or matcher=exhaustive can help. {colmap_said}"
    ))
}

/// The model the mapper left in `sparse` that the dataset keeps.
struct Kept {
    dir: PathBuf,
    summary: SfmSummary,
}

/// Picks the model with the most registered photos among the mapper's
/// `sparse/N`, summarises it (listing the other models), and refuses it
/// when it holds less than `min_share` of the photos `names`.
fn keep_largest(
    sparse: &Path,
    names: &[String],
    colmap_version: &str,
    matcher: Matcher,
    min_share: f64,
) -> Result<Kept, SfmError> {
    let models = mapper_models(sparse)?;
    let Some((_, _, best)) = models.first() else {
        return Err(nothing_registered(
            names.len(),
            "The mapper finished without writing a model (see COLMAP's log above).",
        ));
    };
    let model = binary::read_binary(best)?;
    let mut others = Vec::new();
    for (count, _, dir) in &models[1..] {
        let mut images: Vec<String> = binary::read_images(&dir.join("images.bin"))?
            .into_iter()
            .map(|i| i.name)
            .collect();
        images.sort();
        others.push(OtherModel {
            images_registered: *count,
            images,
        });
    }
    let summary = SfmSummary::of_model(&model, names, colmap_version, matcher.name(), others);
    let share = summary.images_registered as f64 / names.len() as f64;
    if share < min_share {
        let others = if summary.other_models.is_empty() {
            String::new()
        } else {
            format!(
                "; COLMAP also built {} disconnected model(s), of {} photos",
                summary.other_models.len(),
                summary
                    .other_models
                    .iter()
                    .map(|m| m.images_registered.to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        };
        return Err(SfmError::Reconstruction(format!(
            "COLMAP registered only {} of {} photos ({:.0} %, below min_registered_share = {min_share}); left out: {}{others}. More overlap between the photos, matcher=exhaustive, or a lower min_registered_share can help",
            summary.images_registered,
            names.len(),
            100.0 * share,
            first_names(&summary.left_out),
        )));
    }
    Ok(Kept {
        dir: best.clone(),
        summary,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn opts() -> SfmOptions {
        SfmOptions {
            camera: CameraMode::PerFolder,
            camera_model: CameraModel::SimpleRadial,
            max_image_size: 3200,
            max_num_features: 8192,
            matcher: Matcher::Auto,
            exhaustive_max_images: 200,
            sequential_overlap: 10,
            min_registered_share: 0.75,
            extra: vec![],
            threads: 2,
        }
    }

    #[test]
    fn commands_carry_our_options_and_route_extra_ones_by_section() {
        let mut o = opts();
        o.extra = vec![
            "SiftExtraction.max_image_size=1000".into(),
            "Mapper.ba_refine_principal_point = 1".into(),
            "SequentialMatching.loop_detection=0".into(),
        ];
        let c = build_commands(
            &o,
            Matcher::Sequential,
            Path::new("/o/images"),
            Path::new("/w"),
        )
        .unwrap();
        let get = |c: &ColmapCommand, k: &str| c.options.get(k).cloned();
        assert_eq!(
            get(&c.extract, "SiftExtraction.max_image_size").as_deref(),
            Some("1000")
        );
        assert_eq!(
            get(&c.extract, "ImageReader.single_camera_per_folder").as_deref(),
            Some("1")
        );
        assert_eq!(
            get(&c.extract, "ImageReader.single_camera").as_deref(),
            Some("0")
        );
        assert_eq!(
            get(&c.extract, "ImageReader.camera_model").as_deref(),
            Some("SIMPLE_RADIAL")
        );
        assert_eq!(
            get(&c.extract, "image_list_path").as_deref(),
            Some("/w/image_list.txt")
        );
        assert_eq!(c.matcher.subcommand, "sequential_matcher");
        assert_eq!(
            get(&c.matcher, "SequentialMatching.overlap").as_deref(),
            Some("10")
        );
        assert_eq!(
            get(&c.matcher, "SequentialMatching.loop_detection").as_deref(),
            Some("0")
        );
        assert_eq!(
            get(&c.mapper, "Mapper.ba_refine_principal_point").as_deref(),
            Some("1")
        );
        assert_eq!(get(&c.mapper, "Mapper.num_threads").as_deref(), Some("2"));
        assert_eq!(get(&c.mapper, "output_path").as_deref(), Some("/w/sparse"));

        for (bad, says) in [
            ("database_path=/x", "must be Section.name=value"),
            ("Mapper.x", "must be Section.name=value"),
            ("SpatialMatching.max_distance=10", "for another matcher"),
            (
                "PatchMatchStereo.max_image_size=10",
                "section 'PatchMatchStereo'",
            ),
        ] {
            let mut o = opts();
            o.extra = vec![bad.into()];
            let e = build_commands(&o, Matcher::Sequential, Path::new("i"), Path::new("w"))
                .unwrap_err()
                .to_string();
            assert!(e.contains(says), "{bad}: {e}");
        }
    }

    #[test]
    fn auto_matches_exhaustively_up_to_the_limit_then_sequentially() {
        let d = tempfile::tempdir().unwrap();
        let names: Vec<String> = (0..5).map(|i| format!("{i}.jpg")).collect();
        let mut o = opts();
        assert_eq!(
            choose_matcher(&o, d.path(), &names).unwrap().0,
            Matcher::Exhaustive
        );
        o.exhaustive_max_images = 4;
        let (m, why) = choose_matcher(&o, d.path(), &names).unwrap();
        assert_eq!(m, Matcher::Sequential);
        assert!(why.contains("more than exhaustive_max_images = 4"), "{why}");
        o.matcher = Matcher::Spatial;
        let e = choose_matcher(&o, d.path(), &names)
            .unwrap_err()
            .to_string();
        assert!(e.contains("5 of 5 have none"), "{e}");
    }

    #[test]
    fn bad_photo_folders_and_options_are_refused_before_colmap_runs() {
        let d = tempfile::tempdir().unwrap();
        let photos = d.path().join("photos");
        std::fs::create_dir(&photos).unwrap();
        for f in ["a.jpg", "b.png", "readme.txt"] {
            std::fs::write(photos.join(f), b"x").unwrap();
        }
        let (out, work) = (d.path().join("out"), d.path().join("work"));
        let run = |o: &SfmOptions| {
            run_sfm(&photos, &out, &work, o, &EventSink::none())
                .unwrap_err()
                .to_string()
        };
        let e = run(&opts());
        assert!(
            e.contains("2 photo(s) found") && e.contains("at least 3"),
            "{e}"
        );
        let mut o = opts();
        o.min_registered_share = 1.5;
        assert!(run(&o).contains("min_registered_share 1.5"));
        std::fs::write(photos.join("c.tif"), b"x").unwrap();
        o = opts();
        o.extra = vec!["SpatialMatching.max_distance=10".into()];
        assert!(run(&o).contains("for another matcher"));
        assert!(!out.exists() && !work.exists());
        // An option of the matcher chosen is accepted.
        o.matcher = Matcher::Sequential;
        o.extra = vec!["SequentialMatching.quadratic_overlap=0".into()];
        let names = photos::find_photos(&photos).unwrap();
        let (m, _, cmds) = plan(&o, &photos, &names, &out, &work).unwrap();
        assert_eq!(m, Matcher::Sequential);
        assert_eq!(
            cmds.matcher.options["SequentialMatching.quadratic_overlap"],
            "0"
        );
        assert!(!out.exists() && !work.exists());
    }

    fn model_of(names: &[&str]) -> crate::colmap::Model {
        use crate::colmap::{Camera, Image, Model};
        let mut m = Model::default();
        m.cameras.insert(
            1,
            Camera {
                id: 1,
                model: CameraModel::SimpleRadial,
                width: 64,
                height: 48,
                params: vec![50.0, 32.0, 24.0, 0.0],
            },
        );
        for (i, n) in names.iter().enumerate() {
            let id = i as u32 + 1;
            m.images.insert(
                id,
                Image {
                    id,
                    qvec: [1.0, 0.0, 0.0, 0.0],
                    tvec: [0.0; 3],
                    camera_id: 1,
                    name: (*n).into(),
                    points2d: vec![],
                },
            );
        }
        m
    }

    #[test]
    fn the_largest_model_is_kept_and_a_small_share_is_refused_by_name() {
        let d = tempfile::tempdir().unwrap();
        let sparse = d.path();
        let names: Vec<String> = ["a", "b", "c", "d", "e", "f"]
            .map(|n| format!("{n}.jpg"))
            .to_vec();
        for (n, imgs) in [
            ("0", &["e.jpg"][..]),
            ("1", &["a.jpg", "b.jpg", "c.jpg"][..]),
        ] {
            let dir = sparse.join(n);
            std::fs::create_dir(&dir).unwrap();
            binary::write_binary(&model_of(imgs), &dir).unwrap();
        }
        let k = keep_largest(sparse, &names, "COLMAP 3.8", Matcher::Exhaustive, 0.5).unwrap();
        assert!(k.dir.ends_with("1"), "{}", k.dir.display());
        assert_eq!(k.summary.images_registered, 3);
        assert_eq!(k.summary.left_out, ["d.jpg", "e.jpg", "f.jpg"]);
        assert_eq!(
            k.summary.other_models,
            [OtherModel {
                images_registered: 1,
                images: vec!["e.jpg".into()]
            }]
        );
        let e = keep_largest(sparse, &names, "COLMAP 3.8", Matcher::Exhaustive, 0.75)
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.contains("registered only 3 of 6 photos (50 %, below min_registered_share = 0.75)")
                && e.contains("left out: d.jpg, e.jpg, f.jpg")
                && e.contains("1 disconnected model(s), of 1 photos"),
            "{e}"
        );
        let empty = tempfile::tempdir().unwrap();
        let e = keep_largest(empty.path(), &names, "v", Matcher::Exhaustive, 0.5)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("COLMAP registered no photo"), "{e}");
    }
}
