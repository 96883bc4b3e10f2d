//! The voxel hash grid SAGP computes its local statistics in.
//!
//! Cells are cubes of side `ℓ = λ (V_scene / N)^{1/3}` (paper §3.3), with
//! `V_scene` the volume of the axis-aligned bounding box of the Gaussian
//! centres. Only occupied cells exist: a hash map from integer cell
//! coordinates to a dense cell id, then a counting sort of the Gaussians by
//! cell. Cost is `O(N)` and memory does not grow with the empty volume of a
//! city (a few tall towers in a flat suburb would otherwise allocate a dense
//! grid mostly made of air).

use rayon::prelude::*;
use rustc_hash::FxHashMap;

/// Each bounding-box extent is floored at this fraction of the largest one,
/// so a flat scene (all centres on a plane) still has a finite volume and a
/// cell size that is not zero.
const MIN_RELATIVE_EXTENT: f64 = 1e-3;

/// `ℓ = λ (V / N)^{1/3}`; `None` for an empty set or non-positive volume.
pub fn cell_size(lambda: f64, scene_volume: f64, n: usize) -> Option<f64> {
    (n > 0 && scene_volume > 0.0 && scene_volume.is_finite())
        .then(|| lambda * (scene_volume / n as f64).cbrt())
}

/// Bounding box `(min, max)` of the centres (`3N` floats).
pub fn bounding_box(means: &[f32]) -> ([f64; 3], [f64; 3]) {
    means
        .par_chunks_exact(3)
        .fold(
            || ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]),
            |(mut lo, mut hi), p| {
                for a in 0..3 {
                    lo[a] = lo[a].min(p[a] as f64);
                    hi[a] = hi[a].max(p[a] as f64);
                }
                (lo, hi)
            },
        )
        .reduce(
            || ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]),
            |(l1, h1), (l2, h2)| {
                (
                    [l1[0].min(l2[0]), l1[1].min(l2[1]), l1[2].min(l2[2])],
                    [h1[0].max(h2[0]), h1[1].max(h2[1]), h1[2].max(h2[2])],
                )
            },
        )
}

/// Bounding-box volume with each extent floored at `1e-3 ×` the largest;
/// `0` when all centres coincide.
pub fn scene_volume(lo: [f64; 3], hi: [f64; 3]) -> f64 {
    let ext = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
    let max = ext.iter().copied().fold(0.0, f64::max);
    if max <= 0.0 || !max.is_finite() {
        return 0.0;
    }
    ext.iter()
        .map(|&e| e.max(MIN_RELATIVE_EXTENT * max))
        .product()
}

/// Occupied cells and their members.
#[derive(Clone, Debug)]
pub struct CellGrid {
    pub cell_size: f64,
    pub origin: [f64; 3],
    pub scene_volume: f64,
    /// Cell id of every Gaussian.
    pub cell_of: Vec<u32>,
    /// Integer coordinates of every cell.
    pub coords: Vec<[i32; 3]>,
    /// Members of cell `c` are `members[offsets[c]..offsets[c + 1]]`, in
    /// increasing Gaussian index.
    pub offsets: Vec<u32>,
    pub members: Vec<u32>,
    lookup: FxHashMap<[i32; 3], u32>,
}

impl CellGrid {
    /// Buckets the centres (`3N` finite floats, `N < 2³²`) into cells of side
    /// `λ (V/N)^{1/3}`. A degenerate set (all centres at one point) is one cell.
    pub fn build(means: &[f32], lambda: f64) -> CellGrid {
        let n = means.len() / 3;
        assert!(n < u32::MAX as usize, "more than 2^32 Gaussians");
        let (lo, hi) = bounding_box(means);
        let volume = scene_volume(lo, hi);
        let ell = cell_size(lambda, volume, n).unwrap_or(1.0);
        let origin = if n > 0 { lo } else { [0.0; 3] };
        let keys: Vec<[i32; 3]> = means
            .par_chunks_exact(3)
            .map(|p| {
                let c = |a: usize| {
                    let q = ((p[a] as f64 - origin[a]) / ell).floor();
                    q.clamp(i32::MIN as f64, i32::MAX as f64) as i32
                };
                [c(0), c(1), c(2)]
            })
            .collect();
        let mut lookup = FxHashMap::default();
        let mut coords = Vec::new();
        let mut cell_of = Vec::with_capacity(n);
        for k in &keys {
            let id = *lookup.entry(*k).or_insert_with(|| {
                coords.push(*k);
                (coords.len() - 1) as u32
            });
            cell_of.push(id);
        }
        drop(keys);
        // Counting sort by cell id; stable, so members stay index-ordered.
        let mut offsets = vec![0u32; coords.len() + 1];
        for &c in &cell_of {
            offsets[c as usize + 1] += 1;
        }
        for c in 0..coords.len() {
            offsets[c + 1] += offsets[c];
        }
        let mut fill = offsets.clone();
        let mut members = vec![0u32; n];
        for (i, &c) in cell_of.iter().enumerate() {
            members[fill[c as usize] as usize] = i as u32;
            fill[c as usize] += 1;
        }
        CellGrid {
            cell_size: ell,
            origin,
            scene_volume: volume,
            cell_of,
            coords,
            offsets,
            members,
            lookup,
        }
    }

    pub fn cells(&self) -> usize {
        self.coords.len()
    }

    pub fn members(&self, cell: usize) -> &[u32] {
        &self.members[self.offsets[cell] as usize..self.offsets[cell + 1] as usize]
    }

    pub fn count(&self, cell: usize) -> usize {
        (self.offsets[cell + 1] - self.offsets[cell]) as usize
    }

    /// The occupied cells among the 3×3×3 block centred on `cell`
    /// (including itself).
    pub fn neighbourhood(&self, cell: usize) -> impl Iterator<Item = usize> + '_ {
        let [x, y, z] = self.coords[cell];
        (-1i32..=1).flat_map(move |dx| {
            (-1i32..=1).flat_map(move |dy| {
                (-1i32..=1).filter_map(move |dz| {
                    let k = [
                        x.saturating_add(dx),
                        y.saturating_add(dy),
                        z.saturating_add(dz),
                    ];
                    self.lookup.get(&k).map(|&c| c as usize)
                })
            })
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cell_size_follows_the_formula() {
        // 1000 centres filling a 10 × 20 × 5 box: ℓ = 1.2 (1000/1000)^{1/3}.
        assert_eq!(cell_size(1.2, 1000.0, 1000), Some(1.2));
        let mut means = Vec::new();
        for i in 0..1000 {
            let f = i as f32 / 999.0;
            means.extend_from_slice(&[10.0 * f, 20.0 * (1.0 - f), 5.0 * ((i % 7) as f32 / 6.0)]);
        }
        let g = CellGrid::build(&means, 1.2);
        assert!((g.scene_volume - 1000.0).abs() < 1e-3, "{}", g.scene_volume);
        assert!((g.cell_size - 1.2).abs() < 1e-6, "{}", g.cell_size);
        let expect = 1.2 * (1000.0f64 / 1000.0).cbrt();
        assert!((g.cell_size - expect).abs() < 1e-6);
    }

    #[test]
    fn every_gaussian_is_in_exactly_one_cell_and_cells_are_cubes() {
        let means: Vec<f32> = (0..300).map(|i| ((i * 37) % 101) as f32 * 0.1).collect();
        let g = CellGrid::build(&means, 1.2);
        let total: usize = (0..g.cells()).map(|c| g.count(c)).sum();
        assert_eq!(total, 100);
        for c in 0..g.cells() {
            for &i in g.members(c) {
                assert_eq!(g.cell_of[i as usize] as usize, c);
                for a in 0..3 {
                    let lo = g.origin[a] + g.coords[c][a] as f64 * g.cell_size;
                    let p = means[3 * i as usize + a] as f64;
                    assert!(p >= lo - 1e-9 && p < lo + g.cell_size + 1e-9);
                }
            }
            assert!(g.neighbourhood(c).any(|n| n == c));
        }
    }

    #[test]
    fn flat_and_degenerate_sets_still_get_cells() {
        // All on the plane z = 0: the z extent is floored, ℓ stays finite.
        let means: Vec<f32> = (0..100)
            .flat_map(|i| [(i % 10) as f32, (i / 10) as f32, 0.0])
            .collect();
        let g = CellGrid::build(&means, 1.2);
        assert!(g.cell_size.is_finite() && g.cell_size > 0.0);
        let one = CellGrid::build(&[1.0, 2.0, 3.0, 1.0, 2.0, 3.0], 1.2);
        assert_eq!(one.cells(), 1);
        assert_eq!(CellGrid::build(&[], 1.2).cells(), 0);
    }
}
