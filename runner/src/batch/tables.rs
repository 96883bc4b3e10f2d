//! The batch report: `report.md` (the paper-shaped tables), one CSV per
//! table at full precision, and `batch.json` with everything, each written
//! atomically so a reader never sees half a table.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, anyhow};
use urbangs_artifacts::atomic_file;
use urbangs_artifacts::metrics::Metrics;

use super::costs::stage_cost;
use super::{BatchReport, EntryResult, EntryStatus};

pub const REPORT_MD: &str = "report.md";
pub const RENDERING_CSV: &str = "rendering.csv";
pub const GEOMETRY_CSV: &str = "geometry.csv";
pub const EFFICIENCY_CSV: &str = "efficiency.csv";
pub const STAGES_CSV: &str = "stages.csv";
pub const BATCH_JSON: &str = "batch.json";

fn cell(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "—".to_string(), |x| format!("{x:.digits$}"))
}

fn csv_num(v: Option<f64>) -> String {
    // `{}` of an f64 is the shortest text that parses back to the same bits.
    v.map_or_else(String::new, |x| format!("{x}"))
}

fn csv_int(v: Option<u64>) -> String {
    v.map_or_else(String::new, |x| x.to_string())
}

fn md_escape(s: &str) -> String {
    s.replace('|', "\\|").replace('\n', " ")
}

/// The row label: the name, and for a failed entry the reason, shortened.
fn row_label(e: &EntryResult) -> String {
    match (&e.status, &e.error) {
        (EntryStatus::Ok, _) => md_escape(&e.name),
        (EntryStatus::NotRun, _) => format!("{} (not run: interrupted)", md_escape(&e.name)),
        (EntryStatus::Failed, err) => {
            let err = err.as_deref().unwrap_or("failed");
            let short: String = err.chars().take(120).collect();
            let more = if short.len() < err.len() { "…" } else { "" };
            format!(
                "{} (**failed**: {}{more})",
                md_escape(&e.name),
                md_escape(&short)
            )
        }
    }
}

fn m(e: &EntryResult) -> Option<&Metrics> {
    e.metrics.as_ref()
}
/// Stage labels (fan-out items folded into their stage), in first-seen order.
fn stage_columns(entries: &[EntryResult]) -> Vec<String> {
    let mut cols: Vec<String> = Vec::new();
    for e in entries {
        for j in &e.jobs {
            if !cols.contains(&j.stage) {
                cols.push(j.stage.clone());
            }
        }
    }
    cols
}
pub fn markdown(report: &BatchReport) -> String {
    let es = &report.entries;
    let mut s = format!("# Batch `{}`\n\n", report.batch);
    s += "## Rendering (test views)\n\n| Entry | SSIM ↑ | PSNR ↑ | LPIPS ↓ |\n| --- | ---: | ---: | ---: |\n";
    for e in es {
        s += &format!(
            "| {} | {} | {} | {} |\n",
            row_label(e),
            cell(m(e).and_then(|m| m.ssim), 3),
            cell(m(e).and_then(|m| m.psnr), 2),
            cell(m(e).and_then(|m| m.lpips), 3),
        );
    }
    s += "\n## Geometry (mesh vs GT points)\n\nOracle: the same extraction and scoring on the GT depth of the same views.\n\n\
          | Entry | P ↑ | R ↑ | F1 ↑ | F1 oracle | F1 / oracle ↑ | dTau |\n| --- | ---: | ---: | ---: | ---: | ---: | ---: |\n";
    for e in es {
        s += &format!(
            "| {} | {} | {} | {} | {} | {} | {} |\n",
            row_label(e),
            cell(m(e).and_then(|m| m.precision), 3),
            cell(m(e).and_then(|m| m.recall), 3),
            cell(m(e).and_then(|m| m.f1), 3),
            cell(m(e).and_then(|m| m.f1_oracle), 3),
            cell(m(e).and_then(|m| m.f1_over_oracle), 3),
            cell(m(e).and_then(|m| m.dtau), 3),
        );
    }
    s += "\n## Efficiency\n\n| Entry | #GS (M) | Size (MB) | Peak RSS (MB) | Peak stage | Time (min) |\n| --- | ---: | ---: | ---: | --- | ---: |\n";
    for e in es {
        let peak = e.peak_rss();
        s += &format!(
            "| {} | {} | {} | {} | {} | {} |\n",
            row_label(e),
            cell(
                m(e).and_then(|m| m.num_gaussians).map(|n| n as f64 / 1e6),
                3
            ),
            cell(m(e).and_then(|m| m.model_bytes).map(|b| b as f64 / 1e6), 1),
            cell(peak.as_ref().map(|(k, _)| *k as f64 / 1024.0), 0),
            peak.as_ref().map_or("—".into(), |(_, l)| l.clone()),
            cell(e.total_wall_s().map(|w| w / 60.0), 2),
        );
    }
    let cols = stage_columns(es);
    s += "\n## Stage costs (wall s / peak RSS MB; fan-out stages: summed time, largest peak)\n\n| Entry |";
    for c in &cols {
        s += &format!(" {c} |");
    }
    s += "\n| --- |";
    for _ in &cols {
        s += " ---: |";
    }
    s.push('\n');
    for e in es {
        s += &format!("| {} |", md_escape(&e.name));
        for c in &cols {
            let (w, p) = stage_cost(e, c);
            s += &format!(
                " {} / {} |",
                cell(w, 1),
                cell(p.map(|k| k as f64 / 1024.0), 0)
            );
        }
        s.push('\n');
    }
    s += "\nTime and memory are those of the run that executed each stage (from the run records; a \
          stage shared with another entry or cached from an earlier run is charged its original cost). \
          Peak RSS is per stage process (`wait4`), not summed over stages running at once.\n";
    let failed: Vec<&EntryResult> = es.iter().filter(|e| e.status != EntryStatus::Ok).collect();
    if !failed.is_empty() {
        s += "\n## Failed entries\n\n";
        for e in failed {
            s += &format!(
                "* `{}`: {}\n",
                e.name,
                md_escape(e.error.as_deref().unwrap_or("not run (interrupted)"))
            );
        }
    }
    s += "\n## Entries\n\n| Entry | Pipeline | Overrides | Run | Note |\n| --- | --- | --- | --- | --- |\n";
    for e in es {
        s += &format!(
            "| {} | `{}` | {} | {} | {} |\n",
            md_escape(&e.name),
            e.pipeline.display(),
            if e.overrides.is_empty() {
                "—".into()
            } else {
                e.overrides
                    .iter()
                    .map(|o| format!("`{}`", md_escape(o)))
                    .collect::<Vec<_>>()
                    .join(" ")
            },
            e.run_id.as_deref().unwrap_or("—"),
            md_escape(e.note.as_deref().unwrap_or("")),
        );
    }
    s
}

fn status_str(s: EntryStatus) -> &'static str {
    match s {
        EntryStatus::Ok => "ok",
        EntryStatus::Failed => "failed",
        EntryStatus::NotRun => "not_run",
    }
}

fn csv_table(header: &[&str], rows: Vec<Vec<String>>) -> anyhow::Result<Vec<u8>> {
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(header)?;
    for r in rows {
        w.write_record(&r)?;
    }
    w.into_inner().map_err(|e| anyhow!("{e}"))
}

fn lead(e: &EntryResult) -> Vec<String> {
    vec![
        e.name.clone(),
        status_str(e.status).into(),
        e.error.clone().unwrap_or_default(),
    ]
}

/// The CSV files: full-precision values, empty where absent.
pub fn csv_files(report: &BatchReport) -> anyhow::Result<BTreeMap<&'static str, Vec<u8>>> {
    let es = &report.entries;
    let mut files = BTreeMap::new();
    files.insert(
        RENDERING_CSV,
        csv_table(
            &["entry", "status", "error", "ssim", "psnr", "lpips"],
            es.iter()
                .map(|e| {
                    let mut r = lead(e);
                    r.extend([
                        csv_num(m(e).and_then(|m| m.ssim)),
                        csv_num(m(e).and_then(|m| m.psnr)),
                        csv_num(m(e).and_then(|m| m.lpips)),
                    ]);
                    r
                })
                .collect(),
        )?,
    );
    files.insert(
        GEOMETRY_CSV,
        csv_table(
            &[
                "entry",
                "status",
                "error",
                "precision",
                "recall",
                "f1",
                "precision_oracle",
                "recall_oracle",
                "f1_oracle",
                "f1_over_oracle",
                "dtau",
            ],
            es.iter()
                .map(|e| {
                    let mut r = lead(e);
                    r.extend([
                        csv_num(m(e).and_then(|m| m.precision)),
                        csv_num(m(e).and_then(|m| m.recall)),
                        csv_num(m(e).and_then(|m| m.f1)),
                        csv_num(m(e).and_then(|m| m.precision_oracle)),
                        csv_num(m(e).and_then(|m| m.recall_oracle)),
                        csv_num(m(e).and_then(|m| m.f1_oracle)),
                        csv_num(m(e).and_then(|m| m.f1_over_oracle)),
                        csv_num(m(e).and_then(|m| m.dtau)),
                    ]);
                    r
                })
                .collect(),
        )?,
    );
    files.insert(
        EFFICIENCY_CSV,
        csv_table(
            &[
                "entry",
                "status",
                "error",
                "num_gaussians",
                "model_bytes",
                "peak_rss_kib",
                "peak_stage",
                "total_wall_s",
                "this_run_wall_s",
            ],
            es.iter()
                .map(|e| {
                    let peak = e.peak_rss();
                    let mut r = lead(e);
                    r.extend([
                        csv_int(m(e).and_then(|m| m.num_gaussians)),
                        csv_int(m(e).and_then(|m| m.model_bytes)),
                        csv_int(peak.as_ref().map(|(k, _)| *k)),
                        peak.map(|(_, l)| l).unwrap_or_default(),
                        csv_num(e.total_wall_s()),
                        csv_num(e.this_run_wall_s),
                    ]);
                    r
                })
                .collect(),
        )?,
    );
    files.insert(
        STAGES_CSV,
        csv_table(
            &[
                "entry",
                "stage",
                "item",
                "state",
                "key",
                "wall_s",
                "peak_rss_kib",
                "executed_in",
            ],
            es.iter()
                .flat_map(|e| {
                    e.jobs.iter().map(|j| {
                        vec![
                            e.name.clone(),
                            j.stage.clone(),
                            j.item.map(|i| i.to_string()).unwrap_or_default(),
                            serde_json::to_value(j.state)
                                .ok()
                                .and_then(|v| v.as_str().map(str::to_owned))
                                .unwrap_or_default(),
                            j.key.clone().unwrap_or_default(),
                            csv_num(j.wall_s),
                            csv_int(j.peak_rss_kib),
                            j.executed_in.clone().unwrap_or_default(),
                        ]
                    })
                })
                .collect(),
        )?,
    );
    Ok(files)
}

/// Each table is replaced in one step, so a reader never sees half of one.
fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    atomic_file::write_atomic(path, bytes)
        .with_context(|| format!("cannot write {}", path.display()))
}

pub fn write_report(report: &BatchReport, dir: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    write_atomic(&dir.join(REPORT_MD), markdown(report).as_bytes())?;
    for (name, bytes) in csv_files(report)? {
        write_atomic(&dir.join(name), &bytes)?;
    }
    write_atomic(
        &dir.join(BATCH_JSON),
        serde_json::to_string_pretty(report)?.as_bytes(),
    )
}
