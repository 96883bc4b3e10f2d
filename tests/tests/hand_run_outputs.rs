//! A stage run by hand never destroys what it did not make: `--out` must be
//! absent, empty or an earlier output of the same stage; anything else needs
//! `--force`, and an `--out` that is, contains or lies inside an input is
//! refused even with `--force`. Every refusal keeps every byte.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use urbangs_tests::{assert_ok, copy_dir, shared_data, stage_bin};

/// blake3 of every file under `dir`, by relative path.
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, String> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let hash = urbangs_artifacts::manifest::hash_file(&p).unwrap();
                out.insert(p.strip_prefix(dir).unwrap().to_path_buf(), hash);
            }
        }
    }
    out
}

/// `urbangs-colmap-import` of `dataset` into `out` at 1/8 resolution.
fn import(dataset: &Path, out: &Path, extra: &[&str]) -> Output {
    Command::new(stage_bin("urbangs-colmap-import"))
        .arg("--dataset")
        .arg(dataset)
        .args(["--kind", "colmap", "--resolution", "8", "--out"])
        .arg(out)
        .args(extra)
        .output()
        .unwrap()
}

fn refused(out: &Output, needle: &str) {
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "the stage ran:\n{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(stderr.contains(needle), "want {needle:?} in:\n{stderr}");
}

fn ok(out: &Output) {
    assert_ok("the stage", out);
}

#[test]
fn an_out_that_is_or_holds_an_input_is_refused_even_with_force() {
    let tmp = tempfile::tempdir().unwrap();
    let dataset = tmp.path().join("lund_door");
    copy_dir(&shared_data().join("lund_door"), &dataset);
    let before = snapshot(&dataset);

    for (out, how) in [
        (dataset.clone(), "is the input --dataset"),
        (dataset.join("sparse"), "lies inside the input --dataset"),
        (tmp.path().to_path_buf(), "contains the input --dataset"),
        // Another spelling of the same place.
        (dataset.join("images/.."), "is the input --dataset"),
    ] {
        for force in [&[][..], &["--force"][..]] {
            refused(&import(&dataset, &out, force), how);
            assert_eq!(snapshot(&dataset), before, "--out {}", out.display());
        }
    }
}

#[test]
fn a_foreign_out_needs_force_and_an_earlier_output_is_replaced() {
    let tmp = tempfile::tempdir().unwrap();
    let dataset = shared_data().join("lund_door");

    // A folder with the user's own file: refused, the file kept.
    let mine = tmp.path().join("mine");
    std::fs::create_dir(&mine).unwrap();
    std::fs::write(mine.join("notes.txt"), "my notes").unwrap();
    refused(
        &import(&dataset, &mine, &[]),
        "is not an earlier output of this stage",
    );
    assert_eq!(
        std::fs::read_to_string(mine.join("notes.txt")).unwrap(),
        "my notes"
    );
    // A plain file at --out, likewise.
    let file = tmp.path().join("file.txt");
    std::fs::write(&file, "keep").unwrap();
    refused(&import(&dataset, &file, &[]), "is not a directory");
    assert_eq!(std::fs::read_to_string(&file).unwrap(), "keep");

    // An earlier output of the same stage is replaced without asking; an
    // empty folder is used as it is.
    let scene = tmp.path().join("scene");
    ok(&import(&dataset, &scene, &[]));
    ok(&import(&dataset, &scene, &[]));
    let empty = tmp.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    ok(&import(&dataset, &empty, &[]));

    // Another stage's artifact is not this stage's output.
    let synth = |out: &Path, extra: &[&str]| {
        Command::new(stage_bin("urbangs-synth"))
            .args(["--preset", "tiny", "--out"])
            .arg(out)
            .args(extra)
            .output()
            .unwrap()
    };
    refused(
        &synth(&scene, &[]),
        "holds an artifact of urbangs-colmap-import, not of urbangs-synth",
    );
    assert!(scene.join("scene.json").is_file());
    // --force is the user saying so.
    ok(&synth(&mine, &["--force"]));
    assert!(!mine.join("notes.txt").exists());
    assert!(mine.join("manifest.json").is_file());
}
