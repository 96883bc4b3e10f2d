//! Run records: `<ws>/runs/<run-id>.json`. The format lives in
//! `urbangs_artifacts::run_record` (the run report reads it too).

pub use urbangs_artifacts::run_record::*;
