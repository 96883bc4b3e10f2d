//! Headless Chromium for the page tests: finding it, the flags it runs
//! with, and a small DevTools-protocol client over `--remote-debugging-pipe`
//! (JSON messages ending in NUL on file descriptors 3 and 4), so a test can
//! evaluate script in the page and await its promises without a WebSocket;
//! and what the splat viewer checks share (PSNR over covered pixels, the
//! viewer hook's camera object).
//!
//! WebGL2 without a GPU needs SwiftShader opted in: `--disable-gpu` still
//! falls back to it but logs a deprecation message on the console, which
//! the page tests count as an error.

#![allow(dead_code)]

use std::fs::File;
use std::io::{BufRead, BufReader, Write};
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError, channel};
use std::time::{Duration, Instant};

use serde_json::{Value, json};

/// Flags of every headless run: no sandbox (CI runs as root), software
/// WebGL, nothing in the background that would reach for the network, and
/// every host name unresolvable, so a page that needs the network fails.
pub const FLAGS: &[&str] = &[
    "--headless",
    "--no-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--host-resolver-rules=MAP * ~NOTFOUND",
    "--hide-scrollbars",
];

/// Chromium (`$URBANGS_CHROMIUM` or on `PATH`).
pub fn chromium() -> Option<PathBuf> {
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

/// Chromium, or `None` after saying why the test skips; without it a test
/// fails when `URBANGS_REQUIRE_TOOLS=1` (CI).
pub fn chromium_or_skip(what: &str) -> Option<PathBuf> {
    let require = std::env::var("URBANGS_REQUIRE_TOOLS").is_ok_and(|v| v == "1");
    let found = chromium();
    if found.is_none() {
        assert!(
            !require,
            "URBANGS_REQUIRE_TOOLS=1 but Chromium is not installed; `apt-get install chromium` (or set URBANGS_CHROMIUM)"
        );
        eprintln!("SKIPPED: Chromium not installed (`apt-get install chromium`); {what}");
    }
    found
}

/// One headless browser with one page, driven over the DevTools pipe.
pub struct Browser {
    child: Child,
    to_browser: File,
    from_browser: Receiver<Value>,
    next_id: u64,
    session: String,
    /// Console messages, exceptions and log entries of the page so far.
    pub console: Vec<String>,
    log: PathBuf,
    _profile: tempfile::TempDir,
}

fn pipe() -> (OwnedFd, OwnedFd) {
    let mut fds = [0; 2];
    // SAFETY: `fds` has room for the two descriptors pipe2 writes.
    let rc = unsafe { libc::pipe2(fds.as_mut_ptr(), libc::O_CLOEXEC) };
    assert_eq!(rc, 0, "pipe2: {}", std::io::Error::last_os_error());
    // SAFETY: both descriptors were just created and are owned by nobody else.
    unsafe { (OwnedFd::from_raw_fd(fds[0]), OwnedFd::from_raw_fd(fds[1])) }
}

/// Text of a console or log event worth reporting.
fn console_line(msg: &Value) -> Option<String> {
    let p = &msg["params"];
    match msg["method"].as_str()? {
        "Runtime.consoleAPICalled" => {
            let args: Vec<String> = p["args"]
                .as_array()
                .into_iter()
                .flatten()
                .map(|a| {
                    a["value"]
                        .as_str()
                        .map(str::to_owned)
                        .unwrap_or_else(|| a["description"].as_str().unwrap_or("").to_owned())
                })
                .collect();
            Some(format!(
                "console.{}: {}",
                p["type"].as_str()?,
                args.join(" ")
            ))
        }
        "Runtime.exceptionThrown" => Some(format!(
            "exception: {}",
            p["exceptionDetails"]["exception"]["description"]
                .as_str()
                .or(p["exceptionDetails"]["text"].as_str())?
        )),
        "Log.entryAdded" => Some(format!(
            "log {}: {} {}",
            p["entry"]["level"].as_str()?,
            p["entry"]["text"].as_str()?,
            p["entry"]["url"].as_str().unwrap_or("")
        )),
        _ => None,
    }
}

impl Browser {
    /// Starts Chromium with a fresh profile under `tmp` and attaches to its
    /// page, with console, log and page events on.
    pub fn launch(chromium: &Path, tmp: &Path, window: (u32, u32)) -> Browser {
        let profile = tempfile::tempdir_in(tmp).expect("profile dir");
        let log = tmp.join("chromium.log");
        let (child_in, to_browser) = pipe();
        let (from_browser, child_out) = pipe();
        let (cin, cout) = (child_in.as_raw_fd(), child_out.as_raw_fd());
        let mut cmd = Command::new(chromium);
        cmd.args(FLAGS)
            .arg("--remote-debugging-pipe")
            .arg(format!("--window-size={},{}", window.0, window.1))
            .arg(format!("--user-data-dir={}", profile.path().display()))
            .arg("about:blank")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(File::create(&log).expect("chromium log"));
        // SAFETY: only async-signal-safe calls between fork and exec. The
        // pipe ends are first copied above 10, so moving them onto 3 and 4
        // cannot clobber one with the other; dup2 clears close-on-exec.
        unsafe {
            cmd.pre_exec(move || {
                let a = libc::fcntl(cin, libc::F_DUPFD_CLOEXEC, 10);
                let b = libc::fcntl(cout, libc::F_DUPFD_CLOEXEC, 10);
                if a < 0 || b < 0 || libc::dup2(a, 3) < 0 || libc::dup2(b, 4) < 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
        let child = cmd.spawn().expect("starting chromium");
        drop((child_in, child_out));
        let (tx, rx) = channel();
        let reader = File::from(from_browser);
        std::thread::spawn(move || {
            let mut r = BufReader::new(reader);
            let mut buf = Vec::new();
            while r.read_until(0, &mut buf).is_ok_and(|n| n > 0) {
                if buf.last() == Some(&0) {
                    buf.pop();
                }
                if let Ok(v) = serde_json::from_slice::<Value>(&buf)
                    && tx.send(v).is_err()
                {
                    break;
                }
                buf.clear();
            }
        });
        let mut b = Browser {
            child,
            to_browser: File::from(to_browser),
            from_browser: rx,
            next_id: 0,
            session: String::new(),
            console: Vec::new(),
            log,
            _profile: profile,
        };
        let targets = b.call("Target.getTargets", json!({}), false);
        let page = targets["targetInfos"]
            .as_array()
            .and_then(|t| t.iter().find(|t| t["type"] == "page"))
            .and_then(|t| t["targetId"].as_str())
            .unwrap_or_else(|| panic!("no page target: {targets}"))
            .to_owned();
        let attached = b.call(
            "Target.attachToTarget",
            json!({"targetId": page, "flatten": true}),
            false,
        );
        b.session = attached["sessionId"]
            .as_str()
            .expect("a session")
            .to_owned();
        for domain in ["Runtime", "Log", "Page"] {
            b.call(&format!("{domain}.enable"), json!({}), true);
        }
        b
    }

    /// Sends one command and waits for its answer (events meanwhile are
    /// kept); a protocol error or a silent browser fails the test.
    pub fn call(&mut self, method: &str, params: Value, in_page: bool) -> Value {
        self.next_id += 1;
        let id = self.next_id;
        let mut msg = json!({"id": id, "method": method, "params": params});
        if in_page {
            msg["sessionId"] = json!(self.session);
        }
        let mut bytes = serde_json::to_vec(&msg).unwrap();
        bytes.push(0);
        self.to_browser
            .write_all(&bytes)
            .unwrap_or_else(|e| panic!("writing to chromium: {e}\n{}", self.log_tail()));
        let reply = self.wait_for(Duration::from_secs(120), |m| m["id"] == id);
        if let Some(e) = reply.get("error") {
            panic!("{method}: {e}");
        }
        reply["result"].clone()
    }

    /// The first message `want` accepts (console events are recorded).
    fn wait_for(&mut self, timeout: Duration, want: impl Fn(&Value) -> bool) -> Value {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.from_browser.recv_timeout(left) {
                Ok(m) => {
                    if let Some(line) = console_line(&m) {
                        self.console.push(line);
                    }
                    if want(&m) {
                        return m;
                    }
                }
                Err(RecvTimeoutError::Timeout) => {
                    panic!(
                        "chromium did not answer in {timeout:?}\n{}",
                        self.log_tail()
                    )
                }
                Err(RecvTimeoutError::Disconnected) => {
                    panic!("chromium went away\n{}", self.log_tail())
                }
            }
        }
    }

    fn log_tail(&self) -> String {
        let text = std::fs::read_to_string(&self.log).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        lines[lines.len().saturating_sub(20)..].join("\n")
    }

    /// Loads `url` and waits for its load event.
    pub fn open(&mut self, url: &str) {
        self.call("Page.navigate", json!({"url": url}), true);
        let session = self.session.clone();
        self.wait_for(Duration::from_secs(120), |m| {
            m["method"] == "Page.loadEventFired" && m["sessionId"] == session.as_str()
        });
    }

    /// Evaluates `expression` in the page, awaiting a promise; an exception
    /// is an `Err` with its description.
    pub fn eval(&mut self, expression: &str) -> Result<Value, String> {
        let r = self.call(
            "Runtime.evaluate",
            json!({"expression": expression, "awaitPromise": true, "returnByValue": true}),
            true,
        );
        match r.get("exceptionDetails") {
            Some(e) => Err(e["exception"]["description"]
                .as_str()
                .or(e["text"].as_str())
                .unwrap_or("exception")
                .to_owned()),
            None => Ok(r["result"]["value"].clone()),
        }
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Decodes a `data:image/png;base64,` URL.
pub fn png_data_url(url: &str) -> image::RgbImage {
    use base64::Engine as _;
    let b64 = url
        .strip_prefix("data:image/png;base64,")
        .unwrap_or_else(|| panic!("not a PNG data URL: {}", &url[..url.len().min(40)]));
    let bytes = base64::engine::general_purpose::STANDARD
        .decode(b64)
        .expect("base64");
    image::load_from_memory(&bytes).expect("a PNG").into_rgb8()
}

/// PSNR (dB, 8-bit) of `a` against `b` over the pixels `covered` marks.
pub fn psnr_where(a: &image::RgbImage, b: &image::RgbImage, covered: &[bool]) -> f64 {
    assert_eq!(a.dimensions(), b.dimensions(), "image sizes differ");
    let (mut se, mut n) = (0.0, 0usize);
    for ((pa, pb), &c) in a.pixels().zip(b.pixels()).zip(covered) {
        if c {
            for k in 0..3 {
                se += ((pa[k] as f64 - pb[k] as f64) / 255.0).powi(2);
            }
            n += 3;
        }
    }
    assert!(n > 0, "no covered pixels");
    urbangs_engine::metrics::psnr::psnr_from_mse((se / n as f64).max(1e-12))
}

/// The hook's camera object: world-to-camera `R` (row-major) and `t`.
pub fn hook_camera(c: &urbangs_engine::camera::Camera) -> Value {
    let k = &c.intrinsics;
    serde_json::json!({
        "R": c.pose.rotation().transpose().to_cols_array(),
        "t": c.pose.tvec,
        "fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy,
        "width": k.width, "height": k.height,
    })
}

pub fn rgb8(img: &urbangs_engine::image::ImageF32) -> image::RgbImage {
    image::RgbImage::from_raw(img.width as u32, img.height as u32, img.to_u8()).unwrap()
}
