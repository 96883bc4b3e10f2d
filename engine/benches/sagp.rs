//! SAGP scoring time against model size, to show it is linear in N.
//!
//! `cargo bench -p urbangs-engine --bench sagp [-- MAX_MILLIONS]` scores
//! city-like synthetic models (Gaussians on a ground plane and on building
//! facades, log-normal scales, a tenth never hit) of 1, 2, 5 and 10 million
//! Gaussians and prints wall time per stage and per million Gaussians, and
//! the process CPU time (user + system, all threads), which stays
//! meaningful on a machine shared with other jobs.

use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use urbangs_engine::bench::cpu_seconds;
use urbangs_engine::sagp::{
    PruneRule, SagpParams, ScoreInputs, components, keep_mask, sagp_scores,
};

struct Model {
    means: Vec<f32>,
    log_scales: Vec<f32>,
    logits: Vec<f32>,
    hits: Vec<f32>,
}

fn city(n: usize, seed: u64) -> Model {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut m = Model {
        means: Vec::with_capacity(3 * n),
        log_scales: Vec::with_capacity(3 * n),
        logits: Vec::with_capacity(n),
        hits: Vec::with_capacity(n),
    };
    for _ in 0..n {
        let (x, y): (f32, f32) = (rng.random_range(0.0..1000.0), rng.random_range(0.0..1000.0));
        // Half on the ground, half on facades of 50 m blocks up to 80 m tall.
        let p = if rng.random::<bool>() {
            [x, y, rng.random_range(0.0..0.2)]
        } else {
            let fx = (x / 50.0).round() * 50.0;
            [fx, y, rng.random_range(0.0..80.0)]
        };
        m.means.extend_from_slice(&p);
        let base: f32 = rng.random_range(-4.0..0.0);
        for _ in 0..3 {
            m.log_scales.push(base + rng.random_range(-0.5..0.5));
        }
        m.logits.push(rng.random_range(-4.0..4.0));
        m.hits.push(if rng.random::<f32>() < 0.1 {
            0.0
        } else {
            rng.random_range(1.0..500.0f32).floor()
        });
    }
    m
}

fn main() {
    let max_millions: usize = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(10);
    println!(
        "threads: {}",
        std::thread::available_parallelism().map_or(1, |n| n.get())
    );
    println!(
        "{:>10} {:>10} {:>10} {:>10} {:>10} {:>10} {:>12} {:>10} {:>14}",
        "N",
        "cells",
        "comp s",
        "score s",
        "prune s",
        "total s",
        "s / million",
        "cpu s",
        "cpu s / million"
    );
    for millions in [1usize, 2, 5, 10]
        .into_iter()
        .filter(|&m| m <= max_millions)
    {
        let n = millions * 1_000_000;
        let m = city(n, millions as u64);
        let inputs = ScoreInputs {
            means: &m.means,
            log_scales: &m.log_scales,
            opacity_logits: &m.logits,
            hits: &m.hits,
        };
        let cpu0 = cpu_seconds();
        let t0 = Instant::now();
        let c = components(&inputs, &SagpParams::default()).expect("valid synthetic model");
        let t1 = Instant::now();
        let s = sagp_scores(&c);
        let t2 = Instant::now();
        let keep = keep_mask(&s, &m.means, PruneRule::Fraction(0.6));
        let t3 = Instant::now();
        let cpu = cpu_seconds() - cpu0;
        assert_eq!(keep.iter().filter(|k| !**k).count(), n * 6 / 10);
        let total = (t3 - t0).as_secs_f64();
        println!(
            "{:>10} {:>10} {:>10.3} {:>10.3} {:>10.3} {:>10.3} {:>12.3} {:>10.3} {:>14.3}",
            n,
            c.summary.cells,
            (t1 - t0).as_secs_f64(),
            (t2 - t1).as_secs_f64(),
            (t3 - t2).as_secs_f64(),
            total,
            total / millions as f64,
            cpu,
            cpu / millions as f64
        );
    }
}
