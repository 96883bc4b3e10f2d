//! The report stage's page (`urbangs-report`): [`sections`] gathers what
//! the run produced, [`html`] renders it, with [`plot`]'s SVG curves and the
//! [`splat_viewer`] embedded.

pub mod html;
pub mod plot;
pub mod sections;
pub mod splat_viewer;
