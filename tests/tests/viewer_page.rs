//! `urbangs view` on a model of the tiny synthetic city (60 coarse
//! iterations) whose SH coefficients above degree 0 are set to a smooth
//! pattern, so view-dependent colour matters, saved as an INRIA `.ply`:
//!
//! * the page shows, from a test camera, what `urbangs render` renders of
//!   the same `.ply` (PSNR over covered pixels), and a page limited to SH
//!   degree 0 scores far below (the check sees missing view-dependent
//!   colour);
//! * a size limit keeps the most opaque Gaussians and the page says so;
//! * `--serve` serves the page's files on localhost, nothing else;
//! * bad input fails with the file named, and a non-empty `--out` is
//!   refused without touching its files.

mod browser_common;
mod runner_common;

use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use runner_common::Env;
use serde_json::Value;
use urbangs_artifacts::model::{read_model, write_model};
use urbangs_artifacts::scene::{Scene, Split};

const PIPELINE: &str = r#"
dataset: {from: synth, path: null, kind: mill19}
stages:
  synth: {run: synth, params: {preset: tiny, seed: 0}}
  import: {run: colmap-import, inputs: {dataset: $dataset}, params: {kind: mill19}}
  coarse: {run: train, inputs: {scene: import}, params: {mode: coarse, iterations: 60}}
"#;

struct Fixture {
    env: Env,
    ply: PathBuf,
    scene: PathBuf,
}

fn fixture() -> Fixture {
    let mut env = Env::new(PIPELINE);
    env.stage_path = Some(
        urbangs_tests::stage_bin("urbangs-view")
            .parent()
            .unwrap()
            .to_path_buf(),
    );
    let run = env.run(&[]);
    assert_eq!(run.code, 0, "{}\n{}", run.stdout, run.stderr);
    let (mut g, _) = read_model(&env.artifacts("coarse").pop().unwrap()).unwrap();
    assert_eq!(g.sh_degree, 3);
    // A pattern in the higher SH bands (the coarse run is too short to
    // train them), the same for every Gaussian up to a small variation, so
    // blending does not average it away: colours shift by tens of percent
    // with the view direction.
    let k3 = 3 * g.coeffs();
    for i in 0..g.len() {
        for j in 3..k3 {
            let amplitude = if j < 12 { 0.8 } else { 0.15 };
            g.sh[k3 * i + j] = amplitude * (1.3 * j as f32 + 0.05 * (i % 7) as f32).sin();
        }
    }
    let dir = env.root().join("model");
    std::fs::create_dir_all(&dir).unwrap();
    write_model(&dir, &g, Value::Null).unwrap();
    Fixture {
        ply: dir.join(urbangs_artifacts::model::PLY_FILE),
        scene: env.artifacts("import").pop().unwrap(),
        env,
    }
}

fn view_cmd(f: &Fixture) -> Command {
    let mut c = f.env.command();
    c.arg("view").arg(&f.ply).arg("--scene").arg(&f.scene);
    c
}

/// `urbangs view … --out DIR ARGS`: the page it printed.
fn write_page(f: &Fixture, dir: &Path, args: &[&str]) -> (PathBuf, String) {
    let out = view_cmd(f)
        .arg("--out")
        .arg(dir)
        .args(args)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "urbangs view failed:\n{stderr}");
    let page = PathBuf::from(String::from_utf8_lossy(&out.stdout).trim());
    assert_eq!(page, dir.join("index.html"));
    (page, stderr)
}

#[test]
fn urbangs_view_shows_any_model_as_the_renderer_does() {
    let f = fixture();
    let tmp = f.env.root();
    let scene = Scene::read(&f.scene).unwrap();
    let view = &scene.views()[scene.split_indices(Split::Test)[0]];

    // Bad input: the file is named; a folder with files in it is refused.
    let out = f
        .env
        .command()
        .args(["view", "/nonexistent/model.ply"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("/nonexistent/model.ply"),
        "{err}"
    );
    let busy = tmp.join("busy");
    std::fs::create_dir_all(&busy).unwrap();
    std::fs::write(busy.join("notes.txt"), "mine").unwrap();
    let out = view_cmd(&f).arg("--out").arg(&busy).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("not empty"), "{err}");
    assert_eq!(std::fs::read_dir(&busy).unwrap().count(), 1);

    // The renderer's image of the test view, from the same .ply.
    let render = tmp.join("render");
    let mut c = f.env.command();
    c.arg("render")
        .arg("--model")
        .arg(&f.ply)
        .arg("--scene")
        .arg(&f.scene);
    c.args(["--views", &view.name, "--outputs", "rgb,alpha", "--out"])
        .arg(&render);
    let r = f.env.finish(c.output().unwrap());
    assert_eq!(r.code, 0, "{}", r.stderr);
    let reference = image::open(render.join(format!("rgb/{}.png", view.stem())))
        .unwrap()
        .into_rgb8();
    let alpha = image::open(render.join(format!("alpha/{}.png", view.stem())))
        .unwrap()
        .into_luma8();
    let covered: Vec<bool> = alpha.pixels().map(|p| p[0] >= 128).collect();

    let (full, _) = write_page(&f, &tmp.join("full"), &[]);
    let (dc_only, _) = write_page(&f, &tmp.join("dc"), &["--sh-degree", "0"]);
    let (limited, note) = write_page(&f, &tmp.join("limited"), &["--max-mb", "0.05"]);
    assert!(note.contains("most opaque"), "{note}");
    let limited_html = std::fs::read_to_string(&limited).unwrap();
    assert!(
        limited_html.contains("most opaque"),
        "the page says what it left out"
    );

    let Some(chromium) = browser_common::chromium_or_skip("the pages were not opened") else {
        return;
    };
    let mut b = browser_common::Browser::launch(&chromium, tmp, (1000, 900));
    let shot = |b: &mut browser_common::Browser, page: &Path| {
        b.open(&format!("file://{}", page.display()));
        let ready = b.eval("urbangsViewer.ready").expect("the viewer loads");
        let v = b
            .eval(&format!(
                "urbangsViewer.capture({})",
                Value::String(view.name.clone())
            ))
            .expect("capture");
        (
            ready,
            browser_common::png_data_url(v["png"].as_str().unwrap()),
        )
    };
    let (ready, img) = shot(&mut b, &full);
    let p_full = browser_common::psnr_where(&img, &reference, &covered);
    // A moving frame's path: half the width and height off screen, scaled
    // up to the canvas; the same scene, only softer.
    let half = b
        .eval(&format!(
            "urbangsViewer.capture({}, {{fraction: 0.5}})",
            Value::String(view.name.clone())
        ))
        .expect("capture at half resolution");
    let half = browser_common::png_data_url(half["png"].as_str().unwrap());
    assert_eq!(half.dimensions(), reference.dimensions());
    let p_half = browser_common::psnr_where(&half, &reference, &covered);
    let (_, img) = shot(&mut b, &dc_only);
    let p_dc = browser_common::psnr_where(&img, &reference, &covered);
    let (ready_limited, _) = shot(&mut b, &limited);
    eprintln!(
        "urbangs view vs urbangs render (SH degree 3 pattern), view {}: {p_full:.2} dB; \
         half resolution {p_half:.2} dB; the page at SH degree 0: {p_dc:.2} dB; loaded {ready}",
        view.name
    );
    assert!(p_full >= 25.0, "{p_full:.2} dB");
    assert!(
        p_half >= 25.0 && p_half < p_full,
        "half resolution: {p_half:.2} dB (full: {p_full:.2} dB)"
    );
    assert!(
        ready["loadMs"].as_f64() <= ready["sharpMs"].as_f64(),
        "the first picture comes before the full-resolution one: {ready}"
    );
    assert!(
        p_dc < 20.0,
        "without view-dependent colour the page still scores {p_dc:.2} dB"
    );
    let (shown, total) = (
        ready_limited["gaussians"].as_u64().unwrap(),
        ready["gaussians"].as_u64().unwrap(),
    );
    assert!(shown < total && shown > 0, "{shown} of {total}");
    assert!(
        b.console.is_empty(),
        "console messages:\n{}",
        b.console.join("\n")
    );

    // --serve: the page's own files over HTTP on localhost, nothing else.
    // The server runs as its own process (not under the `urbangs` front
    // end, which would outlive it when killed), so the test can stop it.
    let served = tmp.join("served");
    let mut server = Server(
        Command::new(urbangs_tests::stage_bin("urbangs-view"))
            .arg(&f.ply)
            .arg("--scene")
            .arg(&f.scene)
            .arg("--out")
            .arg(&served)
            .args(["--serve", "0"])
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let mut line = String::new();
    BufReader::new(server.0.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let addr = line
        .split("http://")
        .nth(1)
        .and_then(|s| s.split('/').next())
        .unwrap_or_else(|| panic!("no address in {line:?}"))
        .to_owned();
    let get = |path: &str| -> (String, Vec<u8>) {
        let mut s = std::net::TcpStream::connect(&addr).unwrap();
        s.set_read_timeout(Some(std::time::Duration::from_secs(30)))
            .unwrap();
        write!(
            s,
            "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
        )
        .unwrap();
        let mut resp = Vec::new();
        s.read_to_end(&mut resp).unwrap();
        let at = resp
            .windows(4)
            .position(|w| w == b"\r\n\r\n")
            .expect("headers")
            + 4;
        (
            String::from_utf8_lossy(&resp[..at]).into_owned(),
            resp[at..].to_vec(),
        )
    };
    for (path, file) in [
        ("/assets/splats/model.js", "assets/splats/model.js"),
        ("/", "index.html"),
    ] {
        let (head, body) = get(path);
        let want = std::fs::read(served.join(file)).unwrap();
        assert!(head.starts_with("HTTP/1.1 200"), "{head}");
        assert!(
            body == want,
            "{path}: {} bytes served, {} on disk\n{head}",
            body.len(),
            want.len()
        );
    }
    assert!(get("/").0.contains("text/html"));
    let (head, _) = get("/../model/point_cloud.ply");
    assert!(head.starts_with("HTTP/1.1 404"), "{head}");
}

/// The server the test started, stopped however the test ends.
struct Server(std::process::Child);

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}
