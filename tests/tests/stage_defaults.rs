//! A stage's parameter defaults are the engine's: the configuration structs
//! the stages flatten into their parameters (`urbangs_engine::config`) are
//! the one place a default is written, so what `--describe` reports (and a
//! pipeline gets when it names nothing) equals each struct's `Default`.
//! Any copy of a default in a stage binary that drifted would fail here.

use serde::de::DeserializeOwned;
use serde_json::Value;
use urbangs_engine::priors::align::AlignParams;
use urbangs_engine::sagp::SagpParams;
use urbangs_engine::sagp::hook::HookOptions;
use urbangs_engine::train::init::InitOptions;
use urbangs_engine::train::sky::SkyOptions;
use urbangs_engine::train::trainer::TrainConfig;

fn described_params(bin: &str) -> Value {
    let out = urbangs_tests::run_stage_ok(bin, ["--describe"]);
    let mut doc: Value = serde_json::from_slice(&out.stdout).expect("--describe prints JSON");
    doc["params"].take()
}

/// The engine struct `T` read from a stage's described defaults (a
/// flattened struct takes its own keys and ignores the others).
fn as_engine<T: DeserializeOwned>(params: &Value, what: &str) -> T {
    serde_json::from_value(params.clone())
        .unwrap_or_else(|e| panic!("{what} from the described defaults: {e}"))
}

#[test]
fn train_defaults_are_the_engine_defaults() {
    let p = described_params("urbangs-train");
    assert_eq!(
        as_engine::<TrainConfig>(&p, "TrainConfig"),
        TrainConfig::default()
    );
    assert_eq!(
        as_engine::<InitOptions>(&p, "InitOptions"),
        InitOptions::default()
    );
    assert_eq!(
        as_engine::<SkyOptions>(&p, "SkyOptions"),
        SkyOptions::default()
    );
    assert_eq!(
        as_engine::<HookOptions>(&p, "HookOptions"),
        HookOptions::default()
    );
    // The 3DGS values the engine's defaults stand for.
    let d = TrainConfig::default();
    assert_eq!((d.iterations, d.optim.position_lr_init), (30_000, 1.6e-4));
    assert_eq!(
        (d.densify.grad_threshold, d.densify.percent_dense),
        (2e-4, 0.01)
    );
    assert_eq!(d.loss.lambda_dssim, 0.2);
    // Parameter names users already write in pipeline.yaml.
    for key in [
        "densify",
        "densify_grad_threshold",
        "prune_at",
        "w_normal",
        "w_dnormal",
        "w_inv_depth",
        "w_flatten",
        "geometry_min_alpha",
        "sky",
        "sky_spacing_px",
        "prune_method",
        "background",
        "backend",
    ] {
        assert!(p.get(key).is_some(), "train has no parameter {key}");
    }
}

#[test]
fn sagp_and_alignment_defaults_are_the_engine_defaults() {
    let p = described_params("urbangs-sagp");
    assert_eq!(
        as_engine::<SagpParams>(&p, "SagpParams"),
        SagpParams::default()
    );
    let p = described_params("urbangs-align-priors");
    assert_eq!(
        as_engine::<AlignParams>(&p, "AlignParams"),
        AlignParams::default()
    );
}
