//! Eight-lane vectors for the compositing kernels, on stable Rust.
//!
//! Each operation is a fixed eight-iteration loop over an aligned array,
//! which LLVM's straight-line (SLP) vectoriser turns into AVX instructions
//! (SSE ones in the baseline build). Writing the kernels in these types,
//! rather than as one long per-pixel loop left to the loop vectoriser (which
//! can give up on a long loop body and leave a build scalar), is what makes
//! them vector code on every target. (The SLP vectoriser splits the forward
//! kernel's α evaluation into two four-lane halves under AVX2.)
//!
//! Lanes are independent IEEE operations in a fixed order and nothing is
//! fused, so every instruction set gives the same bits.

use std::ops::{Add, AddAssign, BitAnd, BitOr, Div, Mul, Neg, Not, Sub};

/// Lanes per vector.
pub const W: usize = 8;

/// Eight `f32` lanes.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[repr(C, align(32))]
pub struct F8(pub [f32; W]);

/// Eight `u32` lanes (counters and entry indices).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[repr(C, align(32))]
pub struct U8(pub [u32; W]);

/// Eight lane conditions, each all ones (true) or zero (false).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[repr(C, align(32))]
pub struct M8(pub [u32; W]);

#[inline(always)]
fn map<T: Copy, R: Copy + Default>(a: [T; W], f: impl Fn(T) -> R) -> [R; W] {
    let mut r = [R::default(); W];
    for i in 0..W {
        r[i] = f(a[i]);
    }
    r
}

#[inline(always)]
fn zip<T: Copy, R: Copy + Default>(a: [T; W], b: [T; W], f: impl Fn(T, T) -> R) -> [R; W] {
    let mut r = [R::default(); W];
    for i in 0..W {
        r[i] = f(a[i], b[i]);
    }
    r
}

#[inline(always)]
fn flag(b: bool) -> u32 {
    if b { u32::MAX } else { 0 }
}

impl F8 {
    #[inline(always)]
    pub fn splat(v: f32) -> F8 {
        F8([v; W])
    }

    /// Lane-wise minimum as one compare and select (a NaN lane yields `o`;
    /// `f32::min`'s NaN rule would cost extra instructions per lane).
    #[inline(always)]
    pub fn min(self, o: F8) -> F8 {
        F8(zip(self.0, o.0, |a, b| if a < b { a } else { b }))
    }

    /// Lane-wise maximum (a NaN lane yields `o`).
    #[inline(always)]
    pub fn max(self, o: F8) -> F8 {
        F8(zip(self.0, o.0, |a, b| if a > b { a } else { b }))
    }

    #[inline(always)]
    pub fn abs(self) -> F8 {
        F8(map(self.0, f32::abs))
    }

    #[inline(always)]
    pub fn lt(self, o: F8) -> M8 {
        M8(zip(self.0, o.0, |a, b| flag(a < b)))
    }

    #[inline(always)]
    pub fn le(self, o: F8) -> M8 {
        M8(zip(self.0, o.0, |a, b| flag(a <= b)))
    }

    #[inline(always)]
    pub fn gt(self, o: F8) -> M8 {
        M8(zip(self.0, o.0, |a, b| flag(a > b)))
    }

    #[inline(always)]
    pub fn ge(self, o: F8) -> M8 {
        M8(zip(self.0, o.0, |a, b| flag(a >= b)))
    }

    /// The lanes' bit patterns.
    #[inline(always)]
    pub fn to_bits(self) -> U8 {
        U8(map(self.0, f32::to_bits))
    }

    /// Lanes from bit patterns.
    #[inline(always)]
    pub fn from_bits(b: U8) -> F8 {
        F8(map(b.0, f32::from_bits))
    }

    /// Sum of the lanes in a fixed pairwise order (deterministic).
    #[inline(always)]
    pub fn sum(self) -> f32 {
        let v = self.0;
        let a = [v[0] + v[4], v[1] + v[5], v[2] + v[6], v[3] + v[7]];
        let b = [a[0] + a[2], a[1] + a[3]];
        b[0] + b[1]
    }
}

impl U8 {
    #[inline(always)]
    pub fn splat(v: u32) -> U8 {
        U8([v; W])
    }

    /// Lane-wise `self <= o`.
    #[inline(always)]
    pub fn le(self, o: U8) -> M8 {
        M8(zip(self.0, o.0, |a, b| flag(a <= b)))
    }

    #[inline(always)]
    pub fn wrapping_sub(self, o: U8) -> U8 {
        U8(zip(self.0, o.0, u32::wrapping_sub))
    }

    #[inline(always)]
    pub fn wrapping_add(self, o: U8) -> U8 {
        U8(zip(self.0, o.0, u32::wrapping_add))
    }

    #[inline(always)]
    pub fn shift_left(self, n: u32) -> U8 {
        U8(map(self.0, |a| a << n))
    }

    #[inline(always)]
    pub fn max_lane(self) -> u32 {
        self.0.into_iter().fold(0, u32::max)
    }

    #[inline(always)]
    pub fn sum(self) -> u32 {
        self.0.into_iter().sum()
    }
}

impl M8 {
    /// All lanes true.
    pub const ALL: M8 = M8([u32::MAX; W]);

    /// `a` where true, else `b`.
    #[inline(always)]
    pub fn select(self, a: F8, b: F8) -> F8 {
        F8(std::array::from_fn(|i| {
            f32::from_bits((self.0[i] & a.0[i].to_bits()) | (!self.0[i] & b.0[i].to_bits()))
        }))
    }

    /// `a` where true, else `b`.
    #[inline(always)]
    pub fn select_u(self, a: U8, b: U8) -> U8 {
        U8(std::array::from_fn(|i| {
            (self.0[i] & a.0[i]) | (!self.0[i] & b.0[i])
        }))
    }

    /// `v` where true, else zero.
    #[inline(always)]
    pub fn keep(self, v: F8) -> F8 {
        F8(std::array::from_fn(|i| {
            f32::from_bits(self.0[i] & v.0[i].to_bits())
        }))
    }

    /// 1 in true lanes, 0 elsewhere.
    #[inline(always)]
    pub fn ones(self) -> U8 {
        U8(map(self.0, |m| m & 1))
    }
}

macro_rules! lane_op {
    ($t:ident, $tr:ident, $f:ident, $op:tt) => {
        impl $tr for $t {
            type Output = $t;
            #[inline(always)]
            fn $f(self, o: $t) -> $t {
                $t(zip(self.0, o.0, |a, b| a $op b))
            }
        }
    };
}

lane_op!(F8, Add, add, +);
lane_op!(F8, Sub, sub, -);
lane_op!(F8, Mul, mul, *);
lane_op!(F8, Div, div, /);
lane_op!(M8, BitAnd, bitand, &);
lane_op!(M8, BitOr, bitor, |);

impl AddAssign for F8 {
    #[inline(always)]
    fn add_assign(&mut self, o: F8) {
        *self = *self + o;
    }
}

impl AddAssign for U8 {
    #[inline(always)]
    fn add_assign(&mut self, o: U8) {
        *self = self.wrapping_add(o);
    }
}

impl Neg for F8 {
    type Output = F8;
    #[inline(always)]
    fn neg(self) -> F8 {
        F8(map(self.0, |a| -a))
    }
}

impl Not for M8 {
    type Output = M8;
    #[inline(always)]
    fn not(self) -> M8 {
        M8(map(self.0, |a| !a))
    }
}

/// Scalar–vector products and sums (`2.0 * v`, `v * s`).
impl Mul<f32> for F8 {
    type Output = F8;
    #[inline(always)]
    fn mul(self, s: f32) -> F8 {
        self * F8::splat(s)
    }
}

impl Add<f32> for F8 {
    type Output = F8;
    #[inline(always)]
    fn add(self, s: f32) -> F8 {
        self + F8::splat(s)
    }
}

impl Sub<f32> for F8 {
    type Output = F8;
    #[inline(always)]
    fn sub(self, s: f32) -> F8 {
        self - F8::splat(s)
    }
}

impl Mul<F8> for f32 {
    type Output = F8;
    #[inline(always)]
    fn mul(self, v: F8) -> F8 {
        F8::splat(self) * v
    }
}

impl Sub<F8> for f32 {
    type Output = F8;
    #[inline(always)]
    fn sub(self, v: F8) -> F8 {
        F8::splat(self) - v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lanes_match_scalar_arithmetic() {
        let a = F8(std::array::from_fn(|i| i as f32 * 0.37 - 1.1));
        let b = F8(std::array::from_fn(|i| 2.0 - i as f32 * 0.21));
        for i in 0..W {
            let (x, y) = (a.0[i], b.0[i]);
            assert_eq!((a + b).0[i], x + y);
            assert_eq!((a * b - a / b).0[i], x * y - x / y);
            assert_eq!(a.lt(b).select(a, b).0[i], if x < y { x } else { y });
            assert_eq!(a.ge(b).keep(a).0[i], if x >= y { x } else { 0.0 });
        }
        assert_eq!(
            a.sum(),
            ((a.0[0] + a.0[4]) + (a.0[2] + a.0[6])) + ((a.0[1] + a.0[5]) + (a.0[3] + a.0[7]))
        );
        assert_eq!(
            a.lt(b).ones().sum(),
            (0..W).filter(|&i| a.0[i] < b.0[i]).count() as u32
        );
    }
}
