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
//!   Chromium that test skips loudly, unless `URBANGS_REQUIRE_TOOLS=1`;
//! * the page's splat viewer, set to a test camera through its hook, shows
//!   what `urbangs render` renders from that camera (PSNR over the covered
//!   pixels), and a wrong pose convention, a flipped axis, a wrong principal
//!   point or the wrong colours score far below.

mod browser_common;
mod runner_common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use runner_common::{Env, jobs};
use serde_json::Value;
use urbangs_stages::report::html::referenced_assets;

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
    // The oracle row stands beside the F1 (its values checked above).
    for key in ["f1_oracle", "f1_over_oracle"] {
        assert!(m[key].is_f64(), "{key} was measured: {m}");
        assert!(
            numbers.iter().any(|(n, k, _)| n.is_empty() && k == key),
            "{key} missing from the page"
        );
    }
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

/// Loads `page` headless with every host name unresolvable (no network),
/// returns the console lines Chromium logged and the screenshot.
fn browse(browser: &Path, page: &Path, tmp: &Path) -> (Vec<String>, image::RgbImage) {
    let shot = tmp.join("shot.png");
    let profile = tempfile::tempdir_in(tmp).unwrap();
    let out = Command::new(browser)
        .args(browser_common::FLAGS)
        .args([
            "--enable-logging=stderr",
            "--v=0",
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
    let Some(browser) = browser_common::chromium_or_skip("the report was not opened in a browser")
    else {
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

#[test]
fn the_splat_viewer_shows_what_the_renderer_renders() {
    use urbangs_engine::raster::{CpuRasterizer, Rasterizer, RenderOptions};

    let Some(chromium) = browser_common::chromium_or_skip("the splat viewer was not checked")
    else {
        return;
    };
    let run = tiny_run();
    let env = &run.env;
    let tmp = tempfile::tempdir_in(env!("CARGO_TARGET_TMPDIR")).unwrap();
    let model = env.artifacts("merge").pop().unwrap();
    let scene_dir = env.artifacts("import").pop().unwrap();
    let metrics =
        urbangs_artifacts::manifest::Manifest::read(&env.artifacts("metrics").pop().unwrap())
            .unwrap();
    let background = metrics.params["background"].as_str().unwrap().to_owned();
    let scene = urbangs_artifacts::scene::Scene::read(&scene_dir).unwrap();
    let view = scene
        .views()
        .iter()
        .find(|v| v.split == urbangs_artifacts::scene::Split::Test)
        .expect("a test view");

    // What `urbangs render` makes of that camera.
    let out = tmp.path().join("render");
    let mut c = env.command();
    c.arg("render")
        .arg("--model")
        .arg(&model)
        .arg("--scene")
        .arg(&scene_dir)
        .args([
            "--views",
            &view.name,
            "--outputs",
            "rgb,alpha",
            "--background",
            &background,
        ])
        .arg("--out")
        .arg(&out);
    let r = env.finish(c.output().unwrap());
    assert_eq!(r.code, 0, "{}\n{}", r.stdout, r.stderr);
    let reference = image::open(out.join(format!("rgb/{}.png", view.stem())))
        .unwrap()
        .into_rgb8();
    let alpha = image::open(out.join(format!("alpha/{}.png", view.stem())))
        .unwrap()
        .into_luma8();
    // Covered: the renderer's accumulated opacity is at least one half.
    let covered: Vec<bool> = alpha.pixels().map(|p| p[0] >= 128).collect();
    let share = covered.iter().filter(|&&c| c).count() as f64 / covered.len() as f64;
    assert!(
        share > 0.3,
        "only {:.0} % of the view is covered",
        100.0 * share
    );

    let mut b = browser_common::Browser::launch(&chromium, tmp.path(), (1200, 1600));
    b.open(&format!(
        "file://{}",
        run.report.join("report.html").display()
    ));
    let ready = b.eval("urbangsViewer.ready").expect("the viewer loads");
    // Load time is measured on a city-sized model (tests/tests/viewer_load.rs,
    // docs/viewer.md), not asserted here on a shared machine.
    eprintln!("viewer ready: {ready}");
    let capture = |b: &mut browser_common::Browser, spec: &Value, opts: &str| {
        let v = b
            .eval(&format!("urbangsViewer.capture({spec}, {opts})"))
            .expect("capture");
        browser_common::png_data_url(v["png"].as_str().unwrap())
    };
    let score = |img: &image::RgbImage| browser_common::psnr_where(img, &reference, &covered);

    // By name (the page's own camera) and by the scene's camera.
    let by_name = capture(&mut b, &Value::String(view.name.clone()), "{}");
    let by_camera = capture(&mut b, &browser_common::hook_camera(&view.camera), "{}");
    let (p_name, p_camera) = (score(&by_name), score(&by_camera));
    let all = vec![true; covered.len()];
    eprintln!(
        "viewer vs urbangs render, view {}: {p_name:.2} dB over covered pixels ({p_camera:.2} dB \
         from the hook's camera; {:.2} dB over all pixels)",
        view.name,
        browser_common::psnr_where(&by_name, &reference, &all)
    );
    assert!(
        p_name >= 25.0 && p_camera >= 25.0,
        "{p_name:.2} / {p_camera:.2} dB"
    );

    // The check has teeth: each classic mistake scores far below.
    let cam = &view.camera;
    let rot = cam.pose.rotation();
    let centre = cam.pose.center();
    let pose = |r: glam::DMat3, t: glam::DVec3| {
        let mut c = *cam;
        c.pose = urbangs_engine::camera::Pose::from_rotation_translation(r, t);
        c
    };
    let flip = glam::DMat3::from_diagonal(glam::DVec3::new(1.0, -1.0, -1.0));
    let mut upside_down = by_name.clone();
    image::imageops::flip_vertical_in_place(&mut upside_down);
    let wrong = [
        (
            "camera-to-world read as world-to-camera",
            score(&capture(
                &mut b,
                &browser_common::hook_camera(&pose(rot.transpose(), centre)),
                "{}",
            )),
        ),
        (
            "OpenGL camera axes (y up, z backwards)",
            score(&capture(
                &mut b,
                &browser_common::hook_camera(&pose(flip * rot, flip * cam.pose.translation())),
                "{}",
            )),
        ),
        ("image rows bottom-up", score(&upside_down)),
        (
            "block colours instead of SH colour",
            score(&capture(
                &mut b,
                &Value::String(view.name.clone()),
                "{colour: 'blocks'}",
            )),
        ),
    ];
    for (what, p) in &wrong {
        eprintln!("  {what}: {p:.2} dB");
        assert!(
            *p < 20.0,
            "{what} scores {p:.2} dB: the comparison cannot tell"
        );
    }

    // An off-centre principal point and unequal focal lengths, rendered by
    // the renderer `urbangs render` runs; a field-of-view guess (centred
    // principal point) fails.
    let (gaussians, _) = urbangs_artifacts::model::read_model(&model).unwrap();
    let mut odd = *cam;
    let k = &mut odd.intrinsics;
    (k.cx, k.cy, k.fy) = (0.42 * k.width as f64, 0.6 * k.height as f64, 1.1 * k.fy);
    let opts = RenderOptions {
        background: urbangs_engine::config::parse_rgb(&background).unwrap(),
        ..Default::default()
    };
    let (o, _) = CpuRasterizer.forward(&gaussians, &odd, &opts).unwrap();
    let odd_ref = browser_common::rgb8(&o.rgb);
    let odd_cov: Vec<bool> = o.alpha.data.iter().map(|&a| a >= 0.5).collect();
    let p_odd = browser_common::psnr_where(
        &capture(&mut b, &browser_common::hook_camera(&odd), "{}"),
        &odd_ref,
        &odd_cov,
    );
    let mut guess = odd;
    (guess.intrinsics.cx, guess.intrinsics.cy) = (
        guess.intrinsics.width as f64 / 2.0,
        guess.intrinsics.height as f64 / 2.0,
    );
    let p_guess = browser_common::psnr_where(
        &capture(&mut b, &browser_common::hook_camera(&guess), "{}"),
        &odd_ref,
        &odd_cov,
    );
    eprintln!("off-centre camera: {p_odd:.2} dB; with a centred principal point: {p_guess:.2} dB");
    assert!(p_odd >= 25.0, "off-centre camera: {p_odd:.2} dB");
    assert!(
        p_guess < 20.0,
        "a centred principal point scores {p_guess:.2} dB"
    );

    let frame = b.eval("urbangsViewer.frameTime(5)").unwrap();
    eprintln!("frame time: {frame}");

    // The mesh toggle draws the mesh in the same frame: from the test camera
    // it covers the pixels of the report's CPU picture of the mesh from that
    // view (`from_view.png`, white background; the viewer's mesh is the
    // simplified one).
    let mesh = capture(
        &mut b,
        &Value::String(view.name.clone()),
        "{splats: false, mesh: true}",
    );
    let cpu_mesh = image::open(run.report.join("assets/mesh/from_view.png"))
        .unwrap()
        .into_rgb8();
    let bg = urbangs_engine::config::parse_rgb(&background)
        .unwrap()
        .map(|c| (c * 255.0).round() as u8);
    let drawn: Vec<bool> = mesh.pixels().map(|p| p.0 != bg).collect();
    let cpu: Vec<bool> = cpu_mesh.pixels().map(|p| p.0 != [255; 3]).collect();
    let both = drawn.iter().zip(&cpu).filter(|(a, b)| **a && **b).count();
    let either = drawn.iter().zip(&cpu).filter(|(a, b)| **a || **b).count();
    let iou = both as f64 / either.max(1) as f64;
    eprintln!("mesh coverage from the test camera vs the report's mesh picture: IoU {iou:.3}");
    assert!(iou > 0.9, "the mesh does not line up (IoU {iou:.3})");

    controls_work(&mut b, &scene);
    assert!(
        b.console.is_empty(),
        "console messages:\n{}",
        b.console.join("\n")
    );
}

/// The page's controls, driven with real input events: from the overview a
/// click on a camera jumps to its view, a drag turns the view, the wheel
/// zooms and W flies.
fn controls_work(b: &mut browser_common::Browser, scene: &urbangs_artifacts::scene::Scene) {
    let canvas = b
        .eval(
            "(async () => { const c = document.querySelector('.sv-canvas'); c.width = 960; c.height = 720; \
             c.scrollIntoView(); await urbangsViewer.overview(); const r = c.getBoundingClientRect(); \
             return [r.left, r.top, r.width / c.width]; })()",
        )
        .unwrap();
    let (left, top, css) = (
        canvas[0].as_f64().unwrap(),
        canvas[1].as_f64().unwrap(),
        canvas[2].as_f64().unwrap(),
    );
    let view = b.eval("urbangsViewer.view()").unwrap();
    let num = |k: &str| view[k].as_f64().unwrap();
    let r: Vec<f64> = serde_json::from_value(view["R"].clone()).unwrap();
    let t: Vec<f64> = serde_json::from_value(view["t"].clone()).unwrap();
    // Every camera centre on the canvas, then the one farthest from the
    // others (a click picks the nearest within 15 px).
    let on_canvas: Vec<(String, f64, f64)> = scene
        .views()
        .iter()
        .filter_map(|v| {
            let c = v.camera.pose.center();
            let p: Vec<f64> = (0..3)
                .map(|i| r[3 * i] * c.x + r[3 * i + 1] * c.y + r[3 * i + 2] * c.z + t[i])
                .collect();
            let (u, w) = (
                num("fx") * p[0] / p[2] + num("cx"),
                num("fy") * p[1] / p[2] + num("cy"),
            );
            (p[2] > 0.0
                && (20.0..num("width") - 20.0).contains(&u)
                && (20.0..num("height") - 20.0).contains(&w))
            .then(|| (v.name.clone(), u, w))
        })
        .collect();
    let isolation = |i: usize| {
        on_canvas
            .iter()
            .enumerate()
            .filter(|&(j, _)| j != i)
            .map(|(_, o)| (o.1 - on_canvas[i].1).hypot(o.2 - on_canvas[i].2))
            .fold(f64::INFINITY, f64::min)
    };
    let pick = (0..on_canvas.len())
        .max_by(|&a, &b| isolation(a).total_cmp(&isolation(b)))
        .expect("the overview shows some camera");
    assert!(
        isolation(pick) > 15.0,
        "the cameras overlap in the overview"
    );
    let (name, u, w) = on_canvas[pick].clone();
    let mouse = |b: &mut browser_common::Browser, kind: &str, x: f64, y: f64| {
        b.call(
            "Input.dispatchMouseEvent",
            serde_json::json!({"type": kind, "x": left + x * css, "y": top + y * css,
                "button": "left", "buttons": if kind == "mouseReleased" { 0 } else { 1 }, "clickCount": 1}),
            true,
        );
    };
    mouse(b, "mousePressed", u, w);
    mouse(b, "mouseReleased", u, w);
    let after = b.eval("urbangsViewer.view()").unwrap();
    assert_eq!(
        after["camera"],
        name.as_str(),
        "a click on camera {name} at ({u:.0}, {w:.0})"
    );

    // A drag leaves the camera and turns the view; the wheel moves it.
    let (x, y) = (480.0, 360.0);
    mouse(b, "mousePressed", x, y);
    for k in 1..=4 {
        mouse(b, "mouseMoved", x + 20.0 * k as f64, y + 5.0 * k as f64);
    }
    mouse(b, "mouseReleased", x + 80.0, y + 20.0);
    let dragged = b.eval("urbangsViewer.view()").unwrap();
    assert_eq!(dragged["camera"], Value::Null);
    assert_ne!(dragged["R"], after["R"], "the drag turned the view");
    b.call(
        "Input.dispatchMouseEvent",
        serde_json::json!({"type": "mouseWheel", "x": left + x * css, "y": top + y * css, "deltaX": 0, "deltaY": 400}),
        true,
    );
    let zoomed = b.eval("urbangsViewer.view()").unwrap();
    assert_eq!(zoomed["R"], dragged["R"], "zooming keeps the direction");
    assert_ne!(zoomed["t"], dragged["t"], "the wheel moved the eye");

    // Holding W flies forward (the canvas has the focus since the drag).
    let key = |b: &mut browser_common::Browser, kind: &str| {
        b.call(
            "Input.dispatchKeyEvent",
            serde_json::json!({"type": kind, "key": "w", "code": "KeyW", "windowsVirtualKeyCode": 87}),
            true,
        );
    };
    key(b, "keyDown");
    // Held until the eye moves (frames come slower on a loaded machine),
    // for at most five seconds.
    let mut flown = zoomed.clone();
    for _ in 0..50 {
        b.eval("new Promise((r) => setTimeout(r, 100))").unwrap();
        flown = b.eval("urbangsViewer.view()").unwrap();
        if flown["t"] != zoomed["t"] {
            break;
        }
    }
    key(b, "keyUp");
    assert_eq!(flown["R"], zoomed["R"], "flying keeps the direction");
    assert_ne!(flown["t"], zoomed["t"], "W moved the eye");
}
