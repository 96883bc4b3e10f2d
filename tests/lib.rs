//! Helpers shared by the end-to-end tests in `tests/tests/`: locating the
//! built executables and the read-only fixtures in `../shared/data`,
//! running stages, and the tiny synthetic city (imported, and trained
//! briefly) that the stage tests share, made once per test binary.

use std::ffi::OsStr;
use std::fmt::Debug;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

/// The workspace root (the directory holding `pipeline.yaml`).
pub fn workspace_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ has a parent")
        .to_path_buf()
}

/// `../shared/data` next to the checkout (CI lays it out the same way).
pub fn shared_data() -> PathBuf {
    if let Ok(p) = std::env::var("URBANGS_SHARED_DATA") {
        return PathBuf::from(p);
    }
    workspace_root().join("../shared/data")
}

/// Directory holding the built binaries (`target/<profile>`).
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test-binary>
    exe.parent()
        .and_then(|d| d.parent())
        .expect("test binary lives in target/<profile>/deps")
        .to_path_buf()
}

/// Path of a built executable (`urbangs`, `urbangs-synth`, ...).
pub fn bin(name: &str) -> PathBuf {
    bin_dir().join(name)
}
pub mod analytic;

/// Path of a stage executable (`urbangs-synth`, ...), building all stage
/// binaries on first use: `cargo test` builds the test targets of the tests
/// package, not the binaries of the stages package.
///
/// The build selects the whole workspace, as `cargo test --workspace` does:
/// Cargo unifies dependency features over the selected packages, so
/// `-p urbangs-stages` alone resolved some of them differently (clap
/// without the runner's `env` feature, serde) and compiled the engine and
/// every dependency a second time (a fresh CI machine paid minutes for it).
pub fn stage_bin(name: &str) -> PathBuf {
    static BUILT: std::sync::OnceLock<()> = std::sync::OnceLock::new();
    BUILT.get_or_init(|| {
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let mut cmd = std::process::Command::new(cargo);
        cmd.args(["build", "-q", "--workspace", "--bins"])
            .current_dir(workspace_root());
        if bin_dir().ends_with("release") {
            cmd.arg("--release");
        }
        let status = cmd
            .status()
            .expect("running cargo build for the stage binaries");
        assert!(status.success(), "building the stage binaries failed");
    });
    bin(name)
}

/// Runs stage executable `bin` (`urbangs-mesh`, ...) with `args`; its
/// output, whatever its exit status.
pub fn run_stage<I, S>(bin: &str, args: I) -> Output
where
    I: IntoIterator<Item = S>,
    S: AsRef<OsStr>,
{
    Command::new(stage_bin(bin))
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("running {bin}: {e}"))
}

/// [`run_stage`], asserting that the stage succeeded.
pub fn run_stage_ok<I, S>(bin: &str, args: I) -> Output
where
    I: IntoIterator<Item = S> + Clone + Debug,
    S: AsRef<OsStr>,
{
    let out = run_stage(bin, args.clone());
    assert_ok(format!("{bin} {args:?}"), &out);
    out
}

/// Runs `cmd`, asserting that it succeeded.
pub fn run_ok(cmd: &mut Command) -> Output {
    let out = cmd
        .output()
        .unwrap_or_else(|e| panic!("running {cmd:?}: {e}"));
    assert_ok(&cmd, &out);
    out
}

/// Panics unless `out` is a success, naming `what` ran and showing its
/// stdout and stderr.
pub fn assert_ok(what: impl Debug, out: &Output) {
    assert!(
        out.status.success(),
        "{what:?} failed ({}):\n{}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

fn utf8(p: &Path) -> &str {
    p.to_str().expect("temporary paths are UTF-8")
}

/// The `tiny` synthetic city (seed 0) as the pipeline makes it: the dataset
/// (`urbangs-synth`) and its scene (`urbangs-colmap-import --kind mill19`).
/// Shared: tests write their outputs elsewhere.
pub struct TinyCity {
    _dir: tempfile::TempDir,
    pub dataset: PathBuf,
    pub scene: PathBuf,
}

/// The tiny city, made once per test binary.
pub fn tiny_city() -> &'static TinyCity {
    static CITY: OnceLock<TinyCity> = OnceLock::new();
    CITY.get_or_init(|| {
        let dir = tempfile::tempdir_in(target_tmp()).expect("a temporary directory");
        let dataset = dir.path().join("dataset");
        let scene = dir.path().join("scene");
        run_stage_ok(
            "urbangs-synth",
            ["--preset", "tiny", "--seed", "0", "--out", utf8(&dataset)],
        );
        run_stage_ok(
            "urbangs-colmap-import",
            [
                "--kind",
                "mill19",
                "--dataset",
                utf8(&dataset),
                "--out",
                utf8(&scene),
            ],
        );
        TinyCity {
            _dir: dir,
            dataset,
            scene,
        }
    })
}

/// [`tiny_city`] with a model: a 100-iteration coarse training on it.
pub struct TrainedCity {
    _dir: tempfile::TempDir,
    pub dataset: &'static Path,
    pub scene: &'static Path,
    pub model: PathBuf,
}

/// The trained tiny city, made once per test binary.
pub fn tiny_trained_city() -> &'static TrainedCity {
    static CITY: OnceLock<TrainedCity> = OnceLock::new();
    CITY.get_or_init(|| {
        let city = tiny_city();
        let dir = tempfile::tempdir_in(target_tmp()).expect("a temporary directory");
        let model = dir.path().join("model");
        run_stage_ok(
            "urbangs-train",
            [
                "--mode",
                "coarse",
                "--iterations",
                "100",
                "--scene",
                utf8(&city.scene),
                "--out",
                utf8(&model),
            ],
        );
        TrainedCity {
            _dir: dir,
            dataset: &city.dataset,
            scene: &city.scene,
            model,
        }
    })
}

/// `target/tmp`, where the shared fixtures live (a statically held
/// temporary directory is never dropped; `cargo clean` removes these).
fn target_tmp() -> PathBuf {
    let dir = bin_dir()
        .parent()
        .expect("target/<profile> has a parent")
        .join("tmp");
    std::fs::create_dir_all(&dir).expect("creating target/tmp");
    dir
}

/// Copies the tree `from` to `to` (created), for tests that change a
/// fixture: `../shared` is read-only in CI.
pub fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap().flatten() {
        let target = to.join(e.file_name());
        if e.path().is_dir() {
            copy_dir(&e.path(), &target);
        } else {
            std::fs::copy(e.path(), target).unwrap();
        }
    }
}

/// Whether a test can use an external tool (`present`). Without it the
/// test is skipped loudly: this says so on stderr and returns `false` —
/// unless `URBANGS_REQUIRE_TOOLS=1` (CI), where a missing tool fails the
/// test. `install` says how to get it.
pub fn tool_available(present: bool, tool: &str, install: &str) -> bool {
    if present {
        return true;
    }
    let require = std::env::var("URBANGS_REQUIRE_TOOLS").is_ok_and(|v| v == "1");
    assert!(
        !require,
        "URBANGS_REQUIRE_TOOLS=1 but {tool} is not installed; {install}"
    );
    eprintln!("SKIPPED: {tool} is not installed ({install}); this test did not run");
    false
}
