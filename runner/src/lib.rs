//! The `urbangs` front end: the pipeline runner and the git-style
//! dispatcher (`urbangs synth ...` runs `urbangs-synth ...`).
//!
//! Flow of `urbangs run`: [`pipeline`] parses and checks `pipeline.yaml`
//! (with `--set` overrides and `${global}` references), [`stageinfo`] asks
//! every stage executable to `--describe` itself, [`params`] resolves each
//! stage's parameters against those defaults, [`jobs`] turns a stage whose
//! inputs are ready into jobs with cache keys ([`cache`]), [`run`] schedules
//! them on an [`executor`] and publishes verified outputs into the
//! [`workspace`], while [`progress`] draws bars and [`record`] writes the
//! machine-readable run record. `status`, `dag` and `gc` are read-mostly
//! views of the same model.

pub mod batch;
pub mod cache;
pub mod cli;
pub mod dag;
pub mod executor;
pub mod gc;
pub mod jobs;
pub mod params;
pub mod pipeline;
pub mod progress;
pub mod record;
pub mod reference;
pub mod run;
pub mod signals;
pub mod stageinfo;
pub mod status;
pub mod workspace;

pub use cli::main;
