//! Monocular geometry priors (Depth-Anything-V2 style relative depth, DSINE
//! style normals): the math that turns maps produced by external networks
//! into supervision in the scene's metric frame.
//!
//! * [`maps`]: bilinear sampling and resizing of depth and normal maps with
//!   invalid (NaN) pixels masked out;
//! * [`convention`]: depth kinds (inverse relative / relative / metric) and
//!   normal frames (OpenCV / OpenGL, towards / away from the camera);
//! * [`align`]: per-view scale/shift fitting of a prior to the sparse SfM
//!   depths (`median-mad` as CityGaussian / Hierarchical-3DGS, and a robust
//!   least-squares fit), and rejection of outlier views;
//! * [`view`]: the per-view steps from raw maps to training-resolution
//!   metric depth and engine-convention normals.
//!
//! Reading the files belongs to `urbangs_artifacts::prior_maps`.

/// A value given for a named parameter (depth kind, normal frame, method)
/// that is not one of its names.
#[derive(Debug, Clone, thiserror::Error)]
#[error("unknown {what} '{given}'; expected one of: {expected}")]
pub struct UnknownName {
    pub what: &'static str,
    pub given: String,
    pub expected: &'static str,
}

/// `Display`/`FromStr` for a fieldless enum from one name table, so stage
/// parameters (clap) and JSON (serde, kebab-case) spell values the same.
/// Exported so other engine modules with named options (SAGP's methods) use
/// the same spelling rules.
#[macro_export]
#[doc(hidden)]
macro_rules! named_enum {
    ($ty:ident, $what:literal, { $($variant:ident => $name:literal),+ $(,)? }) => {
        impl $ty {
            pub const NAMES: &'static str = concat!($($name, " "),+);
            pub fn name(self) -> &'static str {
                match self { $($ty::$variant => $name),+ }
            }
        }
        impl std::fmt::Display for $ty {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.name())
            }
        }
        impl std::str::FromStr for $ty {
            type Err = $crate::priors::UnknownName;
            fn from_str(s: &str) -> Result<Self, $crate::priors::UnknownName> {
                // Accept `_` for `-`: users and other tools spell them both ways.
                match s.replace('_', "-").as_str() {
                    $($name => Ok($ty::$variant),)+
                    _ => Err($crate::priors::UnknownName { what: $what, given: s.to_owned(), expected: $ty::NAMES }),
                }
            }
        }
    };
}

pub mod align;
pub mod convention;
pub mod maps;
pub mod view;
