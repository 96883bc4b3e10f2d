//! How the engine's knobs are defined, once.
//!
//! A configuration struct (the optimiser's rates, density control, the loss
//! weights, ...) derives `clap::Args`: its fields' `#[arg(long,
//! default_value_t = ...)]` attributes are the only place a default is
//! written. [`defaults`] builds the struct from those attributes, which is
//! what its `Default` returns, and a stage flattens the same struct into its
//! parameters (`#[command(flatten)]`, `#[serde(flatten)]`), so the stage's
//! `--describe`, its flags and the engine's `Default` cannot drift apart.
//! Serde names are the parameter names users write in `pipeline.yaml`.
//!
//! [`named_enum!`](crate::named_enum) gives a fieldless enum one table of
//! names for `Display`, `FromStr` (accepting `_` for `-`) and clap's
//! choices.

pub use clap;
use clap::{Args, Command, FromArgMatches};

/// The value of `T` when no flag is given: every field at the default its
/// `#[arg]` attribute declares.
///
/// # Panics
/// If a field of `T` has no default (a programming error the config's unit
/// tests catch).
pub fn defaults<T: Args + FromArgMatches>() -> T {
    let matches = T::augment_args(Command::new("defaults"))
        .try_get_matches_from(["defaults"])
        .unwrap_or_else(|e| panic!("every configuration field needs a default: {e}"));
    T::from_arg_matches(&matches).unwrap_or_else(|e| panic!("configuration defaults: {e}"))
}

/// A value given for a named parameter (depth kind, normal frame, method)
/// that is not one of its names.
#[derive(Debug, Clone, thiserror::Error)]
#[error("unknown {what} '{given}'; expected one of: {expected}")]
pub struct UnknownName {
    pub what: &'static str,
    pub given: String,
    pub expected: &'static str,
}

/// An RGB colour in `[0, 1]` written `r,g,b`, as background parameters are.
pub fn parse_rgb(s: &str) -> Result<[f32; 3], String> {
    let v: Vec<f32> = s
        .split(',')
        .map(|t| {
            t.trim()
                .parse::<f32>()
                .map_err(|_| format!("'{s}' is not r,g,b: '{}' is not a number", t.trim()))
        })
        .collect::<Result<_, _>>()?;
    match v.as_slice() {
        [r, g, b] if v.iter().all(|c| c.is_finite()) => Ok([*r, *g, *b]),
        _ => Err(format!("'{s}' is not r,g,b (three finite numbers)")),
    }
}

/// `[f32; 3]` as the `r,g,b` string users write (serde `with`).
pub mod rgb_string {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(c: &[f32; 3], s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&format!("{},{},{}", c[0], c[1], c[2]))
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<[f32; 3], D::Error> {
        let text = String::deserialize(d)?;
        super::parse_rgb(&text).map_err(serde::de::Error::custom)
    }
}

/// `Display`/`FromStr` and `clap::ValueEnum` for a fieldless enum from one
/// name table, so stage parameters, JSON (the enum's serde derive, in
/// kebab-case: the same names) and the generated reference spell values the
/// same.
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
            type Err = $crate::config::UnknownName;
            fn from_str(s: &str) -> Result<Self, $crate::config::UnknownName> {
                // Accept `_` for `-`: users and other tools spell them both ways.
                match s.replace('_', "-").as_str() {
                    $($name => Ok($ty::$variant),)+
                    _ => Err($crate::config::UnknownName { what: $what, given: s.to_owned(), expected: $ty::NAMES }),
                }
            }
        }
        impl $crate::config::clap::ValueEnum for $ty {
            fn value_variants<'a>() -> &'a [Self] {
                &[$($ty::$variant),+]
            }
            fn to_possible_value(&self) -> Option<$crate::config::clap::builder::PossibleValue> {
                Some($crate::config::clap::builder::PossibleValue::new(self.name()))
            }
            fn from_str(input: &str, _ignore_case: bool) -> Result<Self, String> {
                <Self as std::str::FromStr>::from_str(input).map_err(|e| e.to_string())
            }
        }
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rgb_parses_three_finite_numbers() {
        assert_eq!(parse_rgb("0, 0.5,1").unwrap(), [0.0, 0.5, 1.0]);
        for bad in ["0,0", "a,b,c", "0,0,0,0", "nan,0,0", ""] {
            assert!(parse_rgb(bad).is_err(), "{bad}");
        }
    }
}
