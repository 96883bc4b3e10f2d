//! Load and frame time of the splat viewer in headless Chromium (software
//! WebGL), for a model of your choice; a measurement, not a check, so it
//! is ignored by default:
//!
//! ```text
//! URBANGS_VIEWER_MODEL=MODEL [URBANGS_VIEWER_SCENE=SCENE] \
//!   cargo test -p urbangs-tests --test viewer_load -- --ignored --nocapture
//! ```
//!
//! (or `URBANGS_VIEWER_PAGE=…/report.html` for a page already written). It
//! writes the page with `urbangs view`, opens it three times in a fresh
//! browser (load = navigation start → first frame drawn, as the viewer's
//! `ready` reports it) and times frames of the first view on the page's
//! canvas, at 1920×1080 and 240×180, and of the overview (everything in
//! view).

mod browser_common;

use std::path::PathBuf;
use std::process::Command;

#[test]
#[ignore = "a measurement: set URBANGS_VIEWER_MODEL and run with --ignored"]
fn viewer_load_and_frame_time() {
    let chromium = browser_common::chromium().expect("chromium");
    let tmp = tempfile::tempdir_in(env!("CARGO_TARGET_TMPDIR")).unwrap();
    let page = match std::env::var_os("URBANGS_VIEWER_PAGE") {
        Some(p) => PathBuf::from(p),
        None => {
            let Some(model) = std::env::var_os("URBANGS_VIEWER_MODEL") else {
                panic!("set URBANGS_VIEWER_MODEL to a model artifact, .safetensors or .ply");
            };
            let dir = tmp.path().join("page");
            let mut c = Command::new(urbangs_tests::stage_bin("urbangs-view"));
            c.arg(model).arg("--out").arg(&dir);
            if let Some(scene) = std::env::var_os("URBANGS_VIEWER_SCENE") {
                c.arg("--scene").arg(scene);
            }
            urbangs_tests::run_ok(&mut c);
            dir.join("index.html")
        }
    };
    let data = page.parent().unwrap().join("assets/splats/model.js");
    let data = std::fs::metadata(&data).map(|m| m.len()).unwrap_or(0);
    eprintln!("model data: {:.1} MB", data as f64 / 1e6);
    let rounds: usize = std::env::var("URBANGS_VIEWER_ROUNDS").map_or(3, |r| r.parse().unwrap());
    for round in 0..rounds {
        let mut b = browser_common::Browser::launch(&chromium, tmp.path(), (1200, 1000));
        b.open(&format!("file://{}", page.display()));
        let ready = b.eval("urbangsViewer.ready").expect("the viewer loads");
        let frame = b.eval("urbangsViewer.frameTime(5)").unwrap();
        eprintln!("load {round}: {ready}\n  frames on the page's canvas: {frame}");
        if round == 0
            && let Some(path) = std::env::var_os("URBANGS_VIEWER_SCREENSHOT")
        {
            use base64::Engine as _;
            // From URBANGS_VIEWER_SCREENSHOT_VIEW: a camera name or
            // `overview` (default: the page's first view).
            match std::env::var("URBANGS_VIEWER_SCREENSHOT_VIEW").as_deref() {
                Ok("overview") => b.eval("urbangsViewer.overview()").unwrap(),
                Ok(name) => b
                    .eval(&format!(
                        "urbangsViewer.setView({})",
                        serde_json::json!(name)
                    ))
                    .unwrap(),
                Err(_) => serde_json::Value::Null,
            };
            b.eval("new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r)))")
                .unwrap();
            // The viewer's element only (toolbar, canvas, status line).
            let r = b
                .eval(
                    "(() => { const r = document.getElementById('splat-viewer').getBoundingClientRect(); \
                     return [r.left + scrollX, r.top + scrollY, r.width, r.height]; })()",
                )
                .unwrap();
            let clip = serde_json::json!({"x": r[0], "y": r[1], "width": r[2], "height": r[3], "scale": 1});
            let shot = b.call(
                "Page.captureScreenshot",
                serde_json::json!({"format": "png", "clip": clip, "captureBeyondViewport": true}),
                true,
            );
            let png = base64::engine::general_purpose::STANDARD
                .decode(shot["data"].as_str().expect("screenshot data"))
                .unwrap();
            std::fs::write(&path, png).unwrap();
        }
        if round == 0 {
            let hd = b
                .eval(
                    "(() => { const c = document.querySelector('.sv-canvas'); \
                     c.width = 1920; c.height = 1080; return urbangsViewer.frameTime(5); })()",
                )
                .unwrap_or_else(|e| serde_json::json!(e));
            eprintln!("  frames at 1920×1080: {hd}");
            let small = b
                .eval(
                    "(() => { const c = document.querySelector('.sv-canvas'); \
                     c.width = 240; c.height = 180; return urbangsViewer.frameTime(5); })()",
                )
                .unwrap_or_else(|e| serde_json::json!(e));
            eprintln!("  frames at 240×180: {small}");
            let overview = b
                .eval(
                    "(async () => { const c = document.querySelector('.sv-canvas'); \
                     c.width = 960; c.height = 720; await urbangsViewer.overview(); \
                     return urbangsViewer.frameTime(5); })()",
                )
                .unwrap_or_else(|e| serde_json::json!(e));
            eprintln!("  frames of the overview at 960×720: {overview}");
        }
        assert!(b.console.is_empty(), "console: {:?}", b.console);
    }
}
