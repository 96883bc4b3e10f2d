//! The run report on the tiny synthetic city, through the runner: synth →
//! import → coarse → SAGP → partition → refine × B → merge → mesh →
//! metrics → report, with very few iterations.
//!
//! * every asset the page references exists (relative paths, inside the
//!   report), and every score on the page equals `metrics.json`'s;
//! * the summary covers every job of the run, the Gaussian counts after
//!   each stage, the training curves, SAGP, the partition and the mesh;
//! * `urbangs report --workspace DIR` regenerates it (only the report runs;
//!   cached jobs show where they were measured) and refuses when upstream
//!   stages are stale;
//! * headless Chromium opens the page from disk with the network disabled,
//!   logs no console messages and paints a non-blank screenshot. Without
//!   Chromium that test skips loudly, unless `URBANGS_REQUIRE_TOOLS=1`.

mod runner_common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use runner_common::{Env, jobs};
use serde_json::Value;
use urbangs_artifacts::report::referenced_assets;

fn pipeline() -> String {
    let weights = urbangs_tests::shared_data().join("lpips/alexnet_lpips_v0.1.safetensors");
    format!(
        r#"
dataset: {{from: synth, path: null, kind: mill19}}
stages:
  synth: {{run: synth, params: {{preset: tiny, seed: 0}}}}
  import: {{run: colmap-import, inputs: {{dataset: $dataset}}, params: {{kind: mill19}}}}
  coarse: {{run: train, inputs: {{scene: import}}, params: {{mode: coarse, iterations: 60}}}}
  sagp: {{run: sagp, inputs: {{model: coarse, scene: import}}}}
  partition:
    run: partition
    inputs: {{model: sagp, scene: import}}
    params: {{block_dim: [2, 1], min_views: 1, picture_size: 200}}
  refine:
    run: train
    foreach: partition.blocks
    inputs: {{scene: import, model: sagp, plan: partition}}
    params: {{mode: refine, iterations: 20}}
  merge: {{run: merge, inputs: {{blocks: refine, plan: partition, coarse: sagp}}}}
  mesh: {{run: mesh, inputs: {{model: merge, scene: import}}, params: {{max_views: 8}}}}
  metrics:
    run: metrics
    inputs: {{model: merge, mesh: mesh, scene: import, plan: partition, reference: sagp}}
    params: {{lpips_weights: "{}"}}
  report:
    run: report
    inputs: {{metrics: metrics, plan: partition, mesh: mesh, scene: import, model: merge, coarse: coarse, sagp: sagp, blocks: refine}}
    params: {{mesh_preview_size: 160x120}}
"#,
        weights.display()
    )
}

/// The tiny run, made once for both tests (under cargo's target tmp dir),
/// and the report its pipeline run wrote. The tests run in parallel and one
/// of them replays the report, so the other must not look for "the latest
/// run's report": that run may still be going.
struct TinyRun {
    env: Env,
    report: PathBuf,
}

fn tiny_run() -> &'static TinyRun {
    static RUN: OnceLock<TinyRun> = OnceLock::new();
    RUN.get_or_init(|| {
        let env = Env {
            tmp: tempfile::tempdir_in(env!("CARGO_TARGET_TMPDIR")).expect("tempdir"),
            stage_path: Some(
                urbangs_tests::stage_bin("urbangs-report")
                    .parent()
                    .expect("bin dir")
                    .to_path_buf(),
            ),
        };
        env.write_pipeline(&pipeline());
        let run = env.run(&["--jobs", "2"]);
        assert_eq!(
            run.code, 0,
            "pipeline failed:\n{}\n{}",
            run.stdout, run.stderr
        );
        let report = report_dir(&env);
        TinyRun { env, report }
    })
}

fn report_dir(env: &Env) -> PathBuf {
    let rec = env.latest_record().expect("a run record");
    let (_, job) = jobs(&rec)
        .into_iter()
        .find(|(l, _)| l == "report")
        .expect("a report job");
    PathBuf::from(job["artifact"].as_str().expect("report artifact"))
}

/// `(view, key, value)` for every `data-key`/`data-value` pair, the view
/// being that of the nearest enclosing `data-view` ("" = the means).
fn page_numbers(html: &str) -> Vec<(String, String, String)> {
    let attr = |s: &str, name: &str| -> Option<String> {
        let i = s.find(&format!("{name}=\""))? + name.len() + 2;
        Some(s[i..i + s[i..].find('"')?].to_string())
    };
    let mut out = Vec::new();
    for chunk in html.split("data-view=\"").skip(1) {
        let view = chunk[..chunk.find('"').unwrap()].to_string();
        for cell in chunk.split("data-key=\"").skip(1) {
            let key = cell[..cell.find('"').unwrap()].to_string();
            let value = attr(cell, "data-value").expect("data-value next to data-key");
            out.push((view.clone(), key, value));
        }
    }
    out
}

fn same(page: &str, json: &Value) -> bool {
    match json {
        Value::Null => page == "null",
        v => page.parse::<f64>().ok() == v.as_f64(),
    }
}

#[test]
fn report_of_a_tiny_run_matches_its_artifacts_and_regenerates() {
    let run = tiny_run();
    let (env, dir) = (&run.env, run.report.clone());
    let html = std::fs::read_to_string(dir.join("report.html")).unwrap();

    // Assets: relative, inside the report, present.
    let assets = referenced_assets(&html);
    assert!(assets.len() > 10, "too few assets: {assets:?}");
    for a in &assets {
        assert!(
            a.is_relative()
                && !a.to_string_lossy().contains("..")
                && !a.to_string_lossy().contains(':'),
            "not a relative link: {}",
            a.display()
        );
        assert!(dir.join(a).is_file(), "missing asset {}", a.display());
    }
    assert!(!html.contains("<link"), "no style sheets from anywhere");
    // The synthetic dataset is named by its preset, not its hash folder.
    assert!(
        html.contains("synth preset tiny, seed 0 (mill19, "),
        "dataset label"
    );
    assert!(
        html.contains("<canvas id=\"mesh-viewer\""),
        "the mesh viewer"
    );

    // Every number equals metrics.json's.
    let metrics_dir = env.artifacts("metrics").pop().unwrap();
    let m: Value =
        serde_json::from_str(&std::fs::read_to_string(metrics_dir.join("metrics.json")).unwrap())
            .unwrap();
    let numbers = page_numbers(&html);
    assert!(numbers.len() >= 9, "{numbers:?}");
    for (view, key, value) in &numbers {
        let json = if view.is_empty() {
            // Nested keys are dotted: `seams.psnr_band`.
            m.pointer(&format!("/{}", key.replace('.', "/")))
                .unwrap_or(&Value::Null)
        } else {
            let v = m["views"]
                .as_array()
                .unwrap()
                .iter()
                .find(|v| v["name"] == view.as_str())
                .unwrap_or_else(|| panic!("page view {view} is not in metrics.json"));
            &v[key.as_str()]
        };
        assert!(
            same(value, json),
            "{view}/{key}: page {value}, metrics.json {json}"
        );
    }
    for v in m["views"].as_array().unwrap() {
        let name = v["name"].as_str().unwrap();
        for key in ["psnr", "ssim", "lpips"] {
            assert!(
                numbers.iter().any(|(n, k, _)| n == name && k == key),
                "{name}/{key} missing from the page"
            );
        }
    }
    assert!(
        m["lpips"].is_f64() && m["f1"].is_f64(),
        "LPIPS and F1 were measured: {m}"
    );
    assert!(
        !html.contains("metrics.json says"),
        "renders disagree with the metrics:\n{html}"
    );

    // Summary: every job of the run, the counts, curves, SAGP, blocks, mesh.
    let rec = env.latest_record().unwrap();
    for (label, _) in jobs(&rec) {
        assert!(
            html.contains(&format!("<tr><td>{label}</td>")),
            "job {label} missing"
        );
    }
    for after in [
        "coarse training",
        "SAGP pruning",
        "refining block 0",
        "merge (final model)",
    ] {
        assert!(html.contains(after), "no count after {after}");
    }
    assert!(html.matches("<svg").count() >= 3, "training curves");
    assert!(html.contains("id=\"sagp\"") && html.contains("id=\"blocks\""));
    // The seamlessness check, with the reference row once views straddle.
    assert!(html.contains("id=\"seams\""), "the seams table");
    if !m["seams"]["views"].as_array().unwrap().is_empty() {
        assert!(
            numbers
                .iter()
                .any(|(_, k, _)| k == "seams.reference.psnr_band"),
            "the reference model's band PSNR"
        );
    }
    let views = html.matches("class=\"view\"").count();
    assert_eq!(views, m["views"].as_array().unwrap().len().min(4));
    for kind in ["gt", "render", "error", "depth", "normal", "dnormal"] {
        assert_eq!(
            html.matches(&format!("_{kind}.png\"")).count(),
            views,
            "{kind} pictures"
        );
    }
    let preview = image::open(dir.join("assets/mesh/preview_0.png"))
        .unwrap()
        .into_rgb8();
    assert_eq!(preview.dimensions(), (160, 120));
    assert!(
        preview.pixels().any(|p| p.0 != [255, 255, 255]),
        "the mesh is in its preview"
    );

    // `urbangs report` reruns only the report.
    let first = rec["run_id"].as_str().unwrap().to_string();
    let mut c = env.command();
    c.arg("report")
        .arg("--workspace")
        .arg(env.ws())
        .args(["--set", "report.views=test:1"]);
    let again = env.finish(c.output().unwrap());
    assert_eq!(again.code, 0, "{}\n{}", again.stdout, again.stderr);
    assert_eq!(again.executed(), vec!["report".to_string()]);
    assert!(again.stdout.contains("report.html"), "{}", again.stdout);
    let html2 = std::fs::read_to_string(report_dir(env).join("report.html")).unwrap();
    assert_eq!(html2.matches("class=\"view\"").count(), 1);
    assert!(
        html2.contains("state-cached") && html2.contains(&first),
        "cached jobs name the run that measured them"
    );

    // ... and refuses to retrain anything.
    let mut c = env.command();
    c.arg("report")
        .arg("--workspace")
        .arg(env.ws())
        .args(["--set", "coarse.iterations=61"]);
    let stale = env.finish(c.output().unwrap());
    assert_eq!(stale.code, 1, "{}\n{}", stale.stdout, stale.stderr);
    assert!(stale.stderr.contains("coarse (stale)"), "{}", stale.stderr);
    assert!(stale.executed().iter().all(|l| l == "report"));
}

/// Chromium, or why there is none.
fn chromium() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("URBANGS_CHROMIUM") {
        return Some(PathBuf::from(p));
    }
    ["chromium", "chromium-browser", "google-chrome"]
        .iter()
        .find_map(|name| {
            std::env::var_os("PATH")?
                .to_str()?
                .split(':')
                .map(|d| Path::new(d).join(name))
                .find(|p| p.is_file())
        })
}

/// Loads `page` headless with every host name unresolvable (no network),
/// returns the console lines Chromium logged and the screenshot.
fn browse(browser: &Path, page: &Path, tmp: &Path) -> (Vec<String>, image::RgbImage) {
    let shot = tmp.join("shot.png");
    let profile = tempfile::tempdir_in(tmp).unwrap();
    let out = Command::new(browser)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--host-resolver-rules=MAP * ~NOTFOUND",
            "--enable-logging=stderr",
            "--v=0",
            "--hide-scrollbars",
            "--window-size=1200,1600",
        ])
        .arg(format!("--user-data-dir={}", profile.path().display()))
        .arg(format!("--screenshot={}", shot.display()))
        .arg(format!("file://{}", page.display()))
        .output()
        .expect("running chromium");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "chromium failed:\n{stderr}");
    let console = stderr
        .lines()
        .filter(|l| {
            l.contains("CONSOLE")
                || l.contains("Failed to load resource")
                || l.contains("net::ERR_")
        })
        .map(str::to_owned)
        .collect();
    (
        console,
        image::open(&shot).expect("a screenshot").into_rgb8(),
    )
}

fn luminance_variance(img: &image::RgbImage) -> f64 {
    let l: Vec<f64> = img
        .pixels()
        .map(|p| 0.299 * p[0] as f64 + 0.587 * p[1] as f64 + 0.114 * p[2] as f64)
        .collect();
    let mean = l.iter().sum::<f64>() / l.len() as f64;
    l.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / l.len() as f64
}

#[test]
fn chromium_opens_the_report_offline_without_console_errors() {
    let require = std::env::var("URBANGS_REQUIRE_TOOLS").is_ok_and(|v| v == "1");
    let Some(browser) = chromium() else {
        assert!(
            !require,
            "URBANGS_REQUIRE_TOOLS=1 but Chromium is not installed; `apt-get install chromium` (or set URBANGS_CHROMIUM)"
        );
        eprintln!(
            "SKIPPED: Chromium not installed (`apt-get install chromium`); the report was not opened in a browser"
        );
        return;
    };
    let run = tiny_run();
    let tmp = tempfile::tempdir_in(env!("CARGO_TARGET_TMPDIR")).unwrap();

    // The checks can fail: a page with a script error and a missing image.
    let bad = tmp.path().join("bad.html");
    std::fs::write(
        &bad,
        "<!DOCTYPE html><html><body><p>x</p><img src=\"assets/none.png\">\
         <script>console.error('deliberate')</script></body></html>",
    )
    .unwrap();
    let (console, _) = browse(&browser, &bad, tmp.path());
    assert!(
        console.iter().any(|l| l.contains("deliberate")),
        "console messages are not captured: {console:?}"
    );

    let (console, shot) = browse(&browser, &run.report.join("report.html"), tmp.path());
    assert!(
        console.is_empty(),
        "console messages:\n{}",
        console.join("\n")
    );
    assert_eq!(shot.dimensions(), (1200, 1600));
    let var = luminance_variance(&shot);
    assert!(
        var > 100.0,
        "the screenshot looks blank (luminance variance {var:.1})"
    );
}
