//! What several stages do with views and pictures: pick views of a scene by
//! a user's description (`test`, `train`, `all`, `test:N`, names or stems),
//! read a background colour, and write `ImageF32`s as 8-bit PNGs (with
//! `urbangs_artifacts::png::save_png`, re-exported here).

use anyhow::{anyhow, bail};
pub use urbangs_artifacts::png::save_png;
use urbangs_artifacts::scene::{Scene, Split};

/// Indices of the views `spec` names: `test`, `train`, `all`, `test:N` /
/// `train:N` / `all:N` (at most N of them, evenly spaced, first and last
/// included), or a comma-separated list of image names or stems.
pub fn select_views(scene: &Scene, spec: &str) -> anyhow::Result<Vec<usize>> {
    let views = scene.views();
    let (set, limit) = match spec.split_once(':') {
        Some((s, n)) => {
            let n: usize = n.trim().parse().map_err(|_| {
                anyhow!("views '{spec}': after ':' comes a count of views, like test:4")
            })?;
            (s.trim(), Some(n))
        }
        None => (spec.trim(), None),
    };
    let picked: Vec<usize> = match set {
        "test" => scene.split_indices(Split::Test),
        "train" => scene.split_indices(Split::Train),
        "all" => (0..views.len()).collect(),
        names => {
            if limit.is_some() {
                bail!("views '{spec}': a count (':N') follows test, train or all, not names");
            }
            names
                .split(',')
                .map(str::trim)
                .map(|n| {
                    views
                        .iter()
                        .position(|v| v.name == n || v.stem() == n)
                        .ok_or_else(|| {
                            anyhow!(
                                "views: no view named '{n}' in the scene (views are named like '{}')",
                                views.first().map_or("", |v| v.name.as_str())
                            )
                        })
                })
                .collect::<anyhow::Result<_>>()?
        }
    };
    if picked.is_empty() {
        bail!("views '{spec}': the scene has no such views");
    }
    Ok(match limit {
        Some(0) => bail!("views '{spec}': the count must be at least 1"),
        Some(n) if n < picked.len() => evenly_spaced(&picked, n),
        _ => picked,
    })
}

/// `n ≥ 1` elements of `v` at evenly spaced positions, first and last kept.
fn evenly_spaced(v: &[usize], n: usize) -> Vec<usize> {
    if n == 1 {
        return vec![v[0]];
    }
    (0..n)
        .map(|i| v[(i * (v.len() - 1) + (n - 1) / 2) / (n - 1)])
        .collect()
}

#[cfg(test)]
mod tests {
    use super::evenly_spaced;

    #[test]
    fn evenly_spaced_keeps_both_ends() {
        let v: Vec<usize> = (10..20).collect();
        assert_eq!(evenly_spaced(&v, 1), vec![10]);
        assert_eq!(evenly_spaced(&v, 2), vec![10, 19]);
        assert_eq!(evenly_spaced(&v, 4), vec![10, 13, 16, 19]);
        assert_eq!(evenly_spaced(&v, 10), v);
    }
}
