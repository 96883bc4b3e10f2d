//! The engine's constants as WGSL, generated from their Rust definitions
//! (`urbangs_engine::raster`, `::sh`, `::loss`), so a kernel can never
//! disagree with the CPU engine about a compositing rule, an SH coefficient
//! or an SSIM stabiliser. Kernels get these lines prepended; the `.wgsl`
//! files do not restate them.

use urbangs_engine::loss::{normal, ssim};
use urbangs_engine::raster;
use urbangs_engine::sh;

/// A WGSL `f32` literal with exactly the bits of `x`: Rust's shortest
/// round-trip decimal, suffixed so WGSL parses it as `f32` directly.
fn f32_literal(x: f32) -> String {
    format!("{x:?}f")
}

fn f32_const(out: &mut String, name: &str, x: f32) {
    out.push_str(&format!("const {name}: f32 = {};\n", f32_literal(x)));
}

/// The compositing rules (tile size, α cap and skip, transmittance stop,
/// dilation, footprint).
pub(crate) fn raster() -> String {
    let mut s = format!("const TILE: u32 = {}u;\n", raster::TILE);
    f32_const(&mut s, "ALPHA_MAX", raster::ALPHA_MAX);
    f32_const(&mut s, "ALPHA_MIN", raster::ALPHA_MIN);
    f32_const(&mut s, "T_MIN", raster::T_MIN);
    f32_const(&mut s, "DILATION", raster::DILATION);
    f32_const(&mut s, "EXTENT_SIGMAS", raster::EXTENT_SIGMAS);
    s
}

/// The real SH basis constants (`C0`, `C1`, `C2_0..4`, `C3_0..6`).
pub(crate) fn sh_basis() -> String {
    let mut s = String::new();
    f32_const(&mut s, "C0", sh::C0);
    f32_const(&mut s, "C1", sh::C1);
    for (i, &c) in sh::C2.iter().enumerate() {
        f32_const(&mut s, &format!("C2_{i}"), c);
    }
    for (i, &c) in sh::C3.iter().enumerate() {
        f32_const(&mut s, &format!("C3_{i}"), c);
    }
    s
}

/// The loss kernels' constants: the SSIM window radius and stabilisers,
/// the shortest normal that counts.
pub(crate) fn loss() -> String {
    let mut s = format!("const SSIM_RADIUS: i32 = {};\n", ssim::RADIUS);
    f32_const(&mut s, "SSIM_C1", ssim::C1);
    f32_const(&mut s, "SSIM_C2", ssim::C2);
    f32_const(&mut s, "MIN_NORMAL_LENGTH", normal::MIN_NORMAL_LENGTH);
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every generated `f32` constant reads back with the Rust bits.
    fn check(src: &str, expect: &[(&str, f32)]) {
        for (name, x) in expect {
            let line = src
                .lines()
                .find(|l| l.starts_with(&format!("const {name}: f32 = ")))
                .unwrap_or_else(|| panic!("{name} missing from:\n{src}"));
            let lit = line
                .rsplit(" = ")
                .next()
                .unwrap()
                .trim_end_matches(";")
                .trim_end_matches('f');
            let back: f32 = lit.parse().unwrap();
            assert_eq!(back.to_bits(), x.to_bits(), "{line}");
        }
    }

    #[test]
    fn constants_carry_the_engine_bits() {
        check(
            &raster(),
            &[
                ("ALPHA_MAX", raster::ALPHA_MAX),
                ("ALPHA_MIN", raster::ALPHA_MIN),
                ("T_MIN", raster::T_MIN),
                ("DILATION", raster::DILATION),
                ("EXTENT_SIGMAS", raster::EXTENT_SIGMAS),
            ],
        );
        assert!(raster().contains(&format!("const TILE: u32 = {}u;", raster::TILE)));
        check(
            &sh_basis(),
            &[("C0", sh::C0), ("C2_4", sh::C2[4]), ("C3_6", sh::C3[6])],
        );
        check(
            &loss(),
            &[
                ("SSIM_C1", ssim::C1),
                ("SSIM_C2", ssim::C2),
                ("MIN_NORMAL_LENGTH", normal::MIN_NORMAL_LENGTH),
            ],
        );
    }
}
