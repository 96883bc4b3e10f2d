//! The `report` artifact: one self-contained `report.html` with an
//! `assets/` folder. The page itself is made by the report stage
//! (`urbangs_stages::report`); this module owns the artifact's kind,
//! schema and file names.

pub const KIND: &str = "report";
pub const SCHEMA_VERSION: u32 = 1;
pub const HTML_FILE: &str = "report.html";
pub const ASSETS_DIR: &str = "assets";
