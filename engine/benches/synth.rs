//! Generation time of the synthetic-city presets, phase by phase.
//!
//! `cargo bench -p urbangs-engine --bench synth [-- PRESET...]` (default:
//! `tiny small`; add `city` for the benchmark preset) builds each preset
//! with seed 0 and times: city + BVH + rig, simulated SfM, rendering every
//! view with its priors, the dense GT cloud and the mesh. File writing is
//! not included (the stage adds PNG/npy/PLY encoding on top). Prints wall
//! time and process CPU time (user + system, all threads), which stays
//! meaningful on a machine shared with other jobs.

use std::time::Instant;

use urbangs_engine::bench::cpu_seconds;
use urbangs_engine::synth::{Preset, Synth, SynthConfig};

fn timed<T>(label: &str, total: &mut (f64, f64), f: impl FnOnce() -> T) -> T {
    let (w0, c0) = (Instant::now(), cpu_seconds());
    let out = f();
    let (w, c) = (w0.elapsed().as_secs_f64(), cpu_seconds() - c0);
    total.0 += w;
    total.1 += c;
    println!("  {label:<28} {w:8.2} s wall {c:8.2} s cpu");
    out
}

fn main() {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with('-'))
        .collect();
    let names = if args.is_empty() {
        vec!["tiny".to_owned(), "small".to_owned()]
    } else {
        args
    };
    println!("threads: {}", rayon::current_num_threads());
    for name in names {
        let Some(preset) = Preset::from_name(&name) else {
            eprintln!("unknown preset '{name}' (tiny, small, city)");
            std::process::exit(2);
        };
        let config = SynthConfig::preset(preset);
        let r = &config.render;
        println!(
            "preset {name}: {}x{} px, {}² samples/px",
            r.width, r.height, r.samples_per_axis
        );
        let mut total = (0.0, 0.0);
        let synth = timed("city + BVH + rig", &mut total, || {
            Synth::new(config.clone(), 0)
        });
        let sfm = timed("simulated SfM", &mut total, || synth.sfm());
        timed(
            &format!("render {} views + priors", synth.views.len()),
            &mut total,
            || {
                for v in &synth.views {
                    let r = synth.render(v);
                    std::hint::black_box(synth.priors(v, &r));
                }
            },
        );
        let dense = timed("dense GT points", &mut total, || synth.dense_points());
        let mesh = timed("GT mesh", &mut total, || synth.mesh());
        println!(
            "  {:<28} {:8.2} s wall {:8.2} s cpu   ({} primitives, {} SfM points, {} GT points, {} triangles)",
            "total",
            total.0,
            total.1,
            synth.scene.shapes.len(),
            sfm.points.len(),
            dense.len(),
            mesh.triangles.len()
        );
    }
}
