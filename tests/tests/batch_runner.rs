//! `urbangs batch` with the fake stage: entries share identical stages
//! through the cache, a failing entry is reported while the others run, the
//! tables carry exactly the entries' metrics.json values, the CSV files
//! parse, malformed batch files are refused with line and column, and `gc`
//! after a batch keeps every entry's artifacts.

mod runner_common;

use std::path::Path;

use runner_common::{Env, Run};
use serde_json::Value;

/// a → b → metrics; `metrics` stands in for the metrics stage by writing
/// the metrics.json it is given.
const PIPELINE: &str = "
stages:
  a: {run: teststage, params: {value: A}}
  b: {run: teststage, inputs: {in: a}, params: {value: B}}
  metrics: {run: teststage, inputs: {in: b}}
";

fn metrics_json(psnr: f64, ssim: f64, lpips: f64, f1: f64, n: u64) -> String {
    serde_json::json!({
        "psnr": psnr, "ssim": ssim, "lpips": lpips,
        "precision": f1 + 0.01, "recall": f1 - 0.01, "f1": f1, "dtau": 0.25,
        "precision_oracle": 0.95, "recall_oracle": 0.93, "f1_oracle": 0.94, "f1_over_oracle": f1 / 0.94,
        "num_gaussians": n, "model_bytes": n * 248, "views": []
    })
    .to_string()
}

fn write(env: &Env, name: &str, text: &str) {
    let text = text.replace('@', &env.root().display().to_string());
    std::fs::write(env.path(name), text).unwrap();
}

fn batch(env: &Env, file: &str, args: &[&str]) -> Run {
    let out = env
        .command()
        .arg("batch")
        .arg(env.path(file))
        .arg("--workspace")
        .arg(env.ws())
        .args(args)
        .output()
        .expect("run urbangs batch");
    env.finish(out)
}

fn report_dir(env: &Env, name: &str) -> std::path::PathBuf {
    env.ws().join("batches").join(name)
}

fn read_csv(path: &Path) -> Vec<std::collections::HashMap<String, String>> {
    let mut r = csv::Reader::from_path(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let header: Vec<String> = r.headers().unwrap().iter().map(str::to_owned).collect();
    r.records()
        .map(|rec| {
            let rec = rec.expect("a well-formed CSV record");
            header
                .iter()
                .cloned()
                .zip(rec.iter().map(str::to_owned))
                .collect()
        })
        .collect()
}

fn records(env: &Env) -> Vec<Value> {
    let mut v: Vec<Value> = std::fs::read_dir(env.ws().join("runs"))
        .unwrap()
        .flatten()
        .filter(|e| e.path().extension().is_some_and(|x| x == "json"))
        .map(|e| serde_json::from_str(&std::fs::read_to_string(e.path()).unwrap()).unwrap())
        .collect();
    v.sort_by(|a, b| {
        a["started_unix"]
            .as_f64()
            .unwrap()
            .total_cmp(&b["started_unix"].as_f64().unwrap())
    });
    v
}

fn job_state(record: &Value, stage: &str) -> String {
    record["jobs"]
        .as_array()
        .unwrap()
        .iter()
        .find(|j| j["stage"] == stage)
        .unwrap_or_else(|| panic!("no job {stage} in {record}"))["state"]
        .as_str()
        .unwrap()
        .to_owned()
}

#[test]
fn entries_share_identical_stages_and_records_are_tagged() {
    let env = Env::new(PIPELINE);
    let m = metrics_json(20.0, 0.7, 0.3, 0.5, 1000);
    write(
        &env,
        "ab.yaml",
        &format!(
            "pipeline: pipeline.yaml\nset: {{metrics.metrics_json: '{m}'}}\nentries:\n  \
             - name: base\n  \
             - name: variant\n    set: {{b.value: B2}}\n  \
             - name: same\n    set: {{a.sleep_ms: 0}}\n"
        ),
    );
    let r = batch(&env, "ab.yaml", &[]);
    r.assert_ok();
    // a is configured identically by all three: one artifact, computed once.
    assert_eq!(env.artifacts("a").len(), 1, "{}", r.stdout);
    assert_eq!(env.artifacts("b").len(), 2);
    let recs = records(&env);
    assert_eq!(recs.len(), 3);
    let tags: Vec<(&str, &str)> = recs
        .iter()
        .map(|r| {
            (
                r["batch"]["batch"].as_str().unwrap(),
                r["batch"]["entry"].as_str().unwrap(),
            )
        })
        .collect();
    assert_eq!(tags, [("ab", "base"), ("ab", "variant"), ("ab", "same")]);
    let ids: Vec<&Value> = recs.iter().map(|r| &r["batch"]["batch_id"]).collect();
    assert!(ids.iter().all(|id| *id == ids[0]), "{ids:?}");
    assert_eq!(job_state(&recs[0], "a"), "executed");
    assert_eq!(job_state(&recs[1], "a"), "cached");
    assert_eq!(job_state(&recs[1], "b"), "executed");
    // `same` differs only in spelling a default: everything is shared.
    for s in ["a", "b", "metrics"] {
        assert_eq!(job_state(&recs[2], s), "cached", "{s}");
    }

    // A cached stage is charged what it cost when it ran.
    let eff = read_csv(&report_dir(&env, "ab").join("efficiency.csv"));
    let total = |name: &str| -> f64 {
        eff.iter().find(|r| r["entry"] == name).unwrap()["total_wall_s"]
            .parse()
            .unwrap()
    };
    assert!(total("base") > 0.0);
    assert_eq!(total("same"), total("base"));
    let stages = read_csv(&report_dir(&env, "ab").join("stages.csv"));
    let a_of = |name: &str| {
        stages
            .iter()
            .find(|r| r["entry"] == name && r["stage"] == "a")
            .unwrap()
            .clone()
    };
    assert_eq!(a_of("variant")["state"], "cached");
    assert_eq!(
        a_of("variant")["executed_in"],
        recs[0]["run_id"].as_str().unwrap()
    );
    assert_eq!(a_of("variant")["wall_s"], a_of("base")["wall_s"]);

    // Running the batch again executes nothing.
    let r = batch(&env, "ab.yaml", &[]);
    r.assert_ok();
    let recs = records(&env);
    assert_eq!(recs.len(), 6);
    for rec in &recs[3..] {
        assert_eq!(rec["executed"], 0, "{rec}");
    }
    // gc after a batch keeps the artifacts of every entry, not only the last.
    let g = env
        .command()
        .args(["gc", "--dry-run", "--workspace"])
        .arg(env.ws())
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&g.stdout);
    assert!(g.status.success());
    assert!(text.contains("would free 0 entries"), "{text}");
}

#[test]
fn tables_hold_the_entries_metrics_exactly() {
    let env = Env::new(PIPELINE);
    let ms = [
        (
            "full",
            metrics_json(24.681234, 0.812345, 0.2345678, 0.546, 2_450_000),
        ),
        ("no-dn", metrics_json(23.9, 0.79, 0.25, 0.501, 2_600_000)),
    ];
    let mut text = String::from("name: t\nentries:\n");
    for (n, m) in &ms {
        text += &format!("  - name: {n}\n    set: {{metrics.metrics_json: '{m}', b.value: {n}}}\n");
    }
    write(&env, "t.yaml", &text);
    let r = batch(&env, "t.yaml", &[]);
    r.assert_ok();
    let dir = report_dir(&env, "t");
    let md = std::fs::read_to_string(dir.join("report.md")).unwrap();
    let rendering = read_csv(&dir.join("rendering.csv"));
    let geometry = read_csv(&dir.join("geometry.csv"));
    let efficiency = read_csv(&dir.join("efficiency.csv"));
    let batch_json: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("batch.json")).unwrap()).unwrap();
    for (i, (name, _)) in ms.iter().enumerate() {
        // The entry's own metrics.json, found through its run record.
        let e = &batch_json["entries"][i];
        assert_eq!(e["name"], *name);
        let mdir = e["metrics_dir"].as_str().unwrap();
        let m: Value = serde_json::from_str(
            &std::fs::read_to_string(Path::new(mdir).join("metrics.json")).unwrap(),
        )
        .unwrap();
        let f = |k: &str| m[k].as_f64().unwrap();
        let row = |t: &[std::collections::HashMap<String, String>]| {
            t.iter().find(|r| r["entry"] == *name).unwrap().clone()
        };
        let (rr, gr, er) = (row(&rendering), row(&geometry), row(&efficiency));
        assert_eq!(rr["status"], "ok");
        for (k, t) in [
            ("psnr", &rr),
            ("ssim", &rr),
            ("lpips", &rr),
            ("precision", &gr),
            ("recall", &gr),
            ("f1", &gr),
            ("precision_oracle", &gr),
            ("recall_oracle", &gr),
            ("f1_oracle", &gr),
            ("f1_over_oracle", &gr),
            ("dtau", &gr),
        ] {
            let v: f64 = t[k].parse().unwrap();
            assert_eq!(v, f(k), "{name} {k}");
        }
        assert_eq!(er["num_gaussians"], m["num_gaussians"].to_string());
        assert_eq!(er["model_bytes"], m["model_bytes"].to_string());
        // The markdown rows show the same values at the paper's precision.
        let rend = format!(
            "| {name} | {:.3} | {:.2} | {:.3} |",
            f("ssim"),
            f("psnr"),
            f("lpips")
        );
        assert!(md.contains(&rend), "missing {rend} in\n{md}");
        let geo = format!(
            "| {name} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} |",
            f("precision"),
            f("recall"),
            f("f1"),
            f("f1_oracle"),
            f("f1_over_oracle"),
            f("dtau")
        );
        assert!(md.contains(&geo), "missing {geo} in\n{md}");
        let n = m["num_gaussians"].as_u64().unwrap() as f64 / 1e6;
        let size = m["model_bytes"].as_u64().unwrap() as f64 / 1e6;
        assert!(
            md.contains(&format!("| {name} | {n:.3} | {size:.1} |")),
            "{md}"
        );
    }
    // The two entries differ, so a table that mixed them up would fail above.
    assert_ne!(rendering[0]["psnr"], rendering[1]["psnr"]);
}

#[test]
fn a_failing_entry_is_reported_and_the_others_still_run() {
    let env = Env::new(PIPELINE);
    std::fs::write(env.path("fail"), "").unwrap();
    let m = metrics_json(20.0, 0.7, 0.3, 0.5, 1000);
    write(
        &env,
        "f.yaml",
        &format!(
            "set: {{metrics.metrics_json: '{m}'}}\nentries:\n  \
             - name: good\n  \
             - name: broken\n    set: {{b.fail_if: '@/fail', b.value: X}}\n  \
             - name: typo\n    set: {{nosuchstage.x: 1}}\n  \
             - name: also-good\n    set: {{b.value: Y}}\n"
        ),
    );
    let r = batch(&env, "f.yaml", &[]);
    assert_eq!(r.code, 1, "{}\n{}", r.stdout, r.stderr);
    assert!(
        r.stderr.contains("2 of 4 entries failed (broken, typo)"),
        "{}",
        r.stderr
    );
    let dir = report_dir(&env, "f");
    let rendering = read_csv(&dir.join("rendering.csv"));
    let status: Vec<(&str, &str)> = rendering
        .iter()
        .map(|r| (r["entry"].as_str(), r["status"].as_str()))
        .collect();
    assert_eq!(
        status,
        [
            ("good", "ok"),
            ("broken", "failed"),
            ("typo", "failed"),
            ("also-good", "ok")
        ]
    );
    let broken = &rendering[1];
    assert!(broken["error"].contains("failing on purpose"), "{broken:?}");
    assert!(broken["psnr"].is_empty());
    assert!(
        rendering[2]["error"].contains("'nosuchstage' is neither a stage"),
        "{:?}",
        rendering[2]
    );
    assert_eq!(rendering[3]["psnr"], "20");
    let md = std::fs::read_to_string(dir.join("report.md")).unwrap();
    assert!(md.contains("| broken (**failed**: b: "), "{md}");
    assert!(md.contains("## Failed entries"), "{md}");
    // The failed entry's a was still shared and its b is retried next time.
    std::fs::remove_file(env.path("fail")).unwrap();
    let r = batch(&env, "f.yaml", &["--only", "broken", "--only", "good"]);
    r.assert_ok();
    let recs = records(&env);
    let last = recs.last().unwrap();
    assert_eq!(last["batch"]["entry"], "broken");
    assert_eq!(job_state(last, "a"), "cached");
    assert_eq!(job_state(last, "b"), "executed");
}

#[test]
fn malformed_batch_files_are_refused_with_line_and_column() {
    let env = Env::new(PIPELINE);
    let cases = [
        (
            "entries:\n  - name: a\n    sett: {a.value: 1}\n",
            "unknown field `sett`",
            "line 3",
        ),
        (
            "entries:\n  - name: a\n    set: {value: 1}\n",
            "must be SECTION.NAME",
            "line 3",
        ),
        ("entries:\n  - name: a\n  set: [oops\n", "", "line"),
        ("entries:\n  - name: a/b\n", "only letters", "line 2"),
        ("entries:\n  - name: a\n  - name: a\n", "defined twice", ""),
    ];
    for (i, (text, want, line)) in cases.iter().enumerate() {
        let f = format!("bad{i}.yaml");
        write(&env, &f, text);
        let r = batch(&env, &f, &[]);
        assert_eq!(r.code, 2, "case {i}: {}", r.stderr);
        assert!(
            r.stderr.contains(&f),
            "case {i} names the file: {}",
            r.stderr
        );
        assert!(
            r.stderr.contains(want) && r.stderr.contains(line),
            "case {i}: {}",
            r.stderr
        );
    }
    // Nothing ran.
    assert!(!env.ws().join("runs").exists());
    let r = batch(&env, "missing.yaml", &[]);
    assert_eq!(r.code, 2);
    assert!(r.stderr.contains("cannot read batch file"), "{}", r.stderr);
    write(&env, "ok.yaml", "entries:\n  - name: a\n");
    let r = batch(&env, "ok.yaml", &["--only", "zz"]);
    assert_eq!(r.code, 2);
    assert!(
        r.stderr.contains("has no entry 'zz' (entries: a)"),
        "{}",
        r.stderr
    );
}

#[test]
fn dry_run_runs_nothing() {
    let env = Env::new(PIPELINE);
    write(
        &env,
        "d.yaml",
        "entries:\n  - name: one\n  - name: two\n    set: {b.value: '2'}\n",
    );
    let r = batch(&env, "d.yaml", &["--dry-run"]);
    r.assert_ok();
    assert!(
        r.stdout.contains("== one") && r.stdout.contains("== two"),
        "{}",
        r.stdout
    );
    assert!(!env.ws().join("runs").exists());

    // An entry that cannot run makes the dry run fail, naming it.
    write(
        &env,
        "bad.yaml",
        "entries:\n  - name: fine\n  - name: broken\n    set: {a.sleep_ms: -1}\n",
    );
    let r = batch(&env, "bad.yaml", &["--dry-run"]);
    assert_eq!(r.code, 2, "{}\n{}", r.stdout, r.stderr);
    assert!(
        r.stderr
            .contains("1 entry cannot run as configured: broken"),
        "{}",
        r.stderr
    );
    assert!(r.stdout.contains("sleep_ms"), "{}", r.stdout);
}
