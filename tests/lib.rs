//! Helpers shared by the end-to-end tests in `tests/tests/`: locating the
//! built executables and the read-only fixtures in `../shared/data`.

use std::path::PathBuf;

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
