//! `urbangs dag`: the pipeline as a Graphviz or Mermaid graph. Needs only
//! `pipeline.yaml` (stages whose executables are not built yet are drawn
//! dashed), so it works while the pipeline is being written.

use std::fmt::Write as _;

use crate::pipeline::{Pipeline, Source};
use crate::stageinfo;

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    Dot,
    Mermaid,
}

struct Node {
    id: String,
    label: String,
    fanout: bool,
    missing: bool,
    skipped: bool,
}

fn nodes(p: &Pipeline) -> Vec<Node> {
    p.stages
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let mut label = format!("{}\\nurbangs-{}", s.id, s.def.run);
            if let Some(f) = &s.def.foreach {
                let _ = write!(label, "\\n× {f}");
            }
            if let Some(mode) = s.params.get("mode").and_then(|m| m.as_str()) {
                let _ = write!(label, " ({mode})");
            }
            let missing = stageinfo::find_executable(&s.def.run).is_none();
            if missing {
                label.push_str("\\n(not built)");
            }
            let skip = p.skip_reason(i);
            if let Some(why) = &skip {
                let _ = write!(label, "\\n(skipped: {why})");
            }
            Node {
                id: s.id.clone(),
                label,
                fanout: s.foreach.is_some(),
                missing,
                skipped: skip.is_some(),
            }
        })
        .collect()
}

/// Edges `(from, to, label)`; the external dataset is the node `dataset`.
fn edges(p: &Pipeline) -> Vec<(String, String, String)> {
    let mut out = Vec::new();
    for &i in &p.order {
        let s = &p.stages[i];
        for (name, src) in &s.inputs {
            let from = match src {
                Source::Stage(d) => p.stages[*d].id.clone(),
                Source::External(_) => "dataset".to_string(),
            };
            out.push((from, s.id.clone(), name.clone()));
        }
        if let Some((src, list)) = &s.foreach
            && !s.inputs.values().any(|v| v == &Source::Stage(*src))
        {
            out.push((
                p.stages[*src].id.clone(),
                s.id.clone(),
                format!("foreach {list}"),
            ));
        }
    }
    out
}

pub fn render(p: &Pipeline, format: Format) -> String {
    let nodes = nodes(p);
    let edges = edges(p);
    let external = p.dataset.path.as_ref();
    let mut s = String::new();
    match format {
        Format::Dot => {
            s.push_str(
                "digraph pipeline {\n  rankdir=LR;\n  node [shape=box, fontname=\"Helvetica\"];\n",
            );
            if let Some(path) = external {
                let _ = writeln!(
                    s,
                    "  \"dataset\" [label=\"dataset\\n{}\", shape=folder];",
                    path.display().to_string().replace('"', "'")
                );
            }
            for n in &nodes {
                let mut attrs = vec![format!("label=\"{}\"", n.label)];
                if n.fanout {
                    attrs.push("shape=box3d".into());
                }
                if n.missing || n.skipped {
                    attrs.push("style=dashed".into());
                }
                let _ = writeln!(s, "  \"{}\" [{}];", n.id, attrs.join(", "));
            }
            for (a, b, l) in &edges {
                let _ = writeln!(s, "  \"{a}\" -> \"{b}\" [label=\"{l}\"];");
            }
            s.push_str("}\n");
        }
        Format::Mermaid => {
            s.push_str("flowchart LR\n");
            if let Some(path) = external {
                let _ = writeln!(s, "  dataset[(\"dataset<br/>{}\")]", path.display());
            }
            for n in &nodes {
                let label = n.label.replace("\\n", "<br/>");
                let (open, close) = if n.fanout { ("[[", "]]") } else { ("[", "]") };
                let _ = writeln!(s, "  {}{open}\"{label}\"{close}", n.id);
            }
            for (a, b, l) in &edges {
                let _ = writeln!(s, "  {a} -->|{l}| {b}");
            }
            let dashed: Vec<&str> = nodes
                .iter()
                .filter(|n| n.missing || n.skipped)
                .map(|n| n.id.as_str())
                .collect();
            if !dashed.is_empty() {
                s.push_str("  classDef pending stroke-dasharray: 5 5\n");
                let _ = writeln!(s, "  class {} pending", dashed.join(","));
            }
        }
    }
    s
}
