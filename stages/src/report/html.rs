//! The report page: [`Report`] is what the page shows and [`render_html`]
//! turns it into one self-contained `report.html` beside its `assets/`
//! folder (relative links only, no script or style from the network, so it
//! opens from disk).
//!
//! Numbers that come from `metrics.json` are written twice: formatted for
//! people, and exactly (shortest round-trip form) in a `data-value`
//! attribute, so a test can check the page against the JSON.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use urbangs_artifacts::metrics::{Metrics, Seams};
pub use urbangs_artifacts::report::{ASSETS_DIR, HTML_FILE, KIND, SCHEMA_VERSION};
use urbangs_artifacts::sfm::summary::SfmSummary;

use super::splat_viewer;

/// Escapes text for HTML element content and attribute values.
pub fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// One job of the run (`refine[2]`), as the summary table shows it.
#[derive(Clone, Debug, Default)]
pub struct JobRow {
    pub label: String,
    /// executed, cached, failed, blocked, or running (the report itself).
    pub state: String,
    pub wall_s: Option<f64>,
    pub peak_rss_kib: Option<u64>,
    /// For a cached job: the run that executed it (where the wall time and
    /// memory were measured), when a record of it is left.
    pub measured_in: Option<String>,
}

#[derive(Clone, Debug, Default)]
pub struct RunSection {
    pub run_id: String,
    pub status: String,
    pub command: String,
    pub jobs: Vec<JobRow>,
}

/// A picture with its caption (`path` relative to the report).
#[derive(Clone, Debug)]
pub struct Picture {
    pub path: String,
    pub caption: String,
}

/// The pictures of one test view; its scores come from the metrics by name.
#[derive(Clone, Debug)]
pub struct ViewPanel {
    pub name: String,
    pub pictures: Vec<Picture>,
}

#[derive(Clone, Debug)]
pub struct BlockRow {
    pub index: usize,
    pub owned: usize,
    pub shared: usize,
    pub views: usize,
    pub refined: bool,
    /// Gaussians the refined block wrote (None: not refined / not wired).
    pub gaussians_after: Option<u64>,
}

#[derive(Clone, Debug, Default)]
pub struct PartitionSection {
    pub picture: Option<Picture>,
    pub blocks: Vec<BlockRow>,
}

#[derive(Clone, Debug)]
pub struct SagpSection {
    pub method: String,
    pub before: u64,
    pub after: u64,
    pub histogram: Option<Picture>,
}

#[derive(Clone, Debug, Default)]
pub struct MeshSection {
    pub vertices: Option<u64>,
    pub triangles: Option<u64>,
    pub previews: Vec<Picture>,
    /// Script asset written by [`mesh_viewer_data`]: when present, the
    /// page embeds the interactive viewer.
    pub viewer_data: Option<String>,
    /// Triangles the viewer shows (a simplified mesh).
    pub viewer_triangles: Option<u64>,
}

/// Everything the page shows.
#[derive(Clone, Debug, Default)]
pub struct Report {
    pub title: String,
    pub dataset: Option<String>,
    pub run: Option<RunSection>,
    /// How the geometry terms were supervised (monocular priors on how many
    /// views, or self-supervised), from the coarse stage's statistics.
    pub geometry_supervision: Option<String>,
    /// `(after stage, #Gaussians)`, pipeline order.
    pub gaussians: Vec<(String, u64)>,
    pub metrics: Metrics,
    pub views: Vec<ViewPanel>,
    /// Inline SVG charts.
    pub curves: Vec<String>,
    pub partition: Option<PartitionSection>,
    pub sagp: Option<SagpSection>,
    pub mesh: Option<MeshSection>,
    /// Structure from motion, when the dataset was made from photos.
    pub sfm: Option<SfmSummary>,
    /// The interactive splat viewer of the final model.
    pub splats: Option<splat_viewer::ViewerSection>,
    /// Downloadable files, `(path, label)`.
    pub files: Vec<(String, String)>,
    /// What the report could not show, and why.
    pub notes: Vec<String>,
}

const STYLE: &str = "body{font-family:system-ui,sans-serif;margin:0 auto;padding:1em 2em;max-width:84em;color:#222}\
h1{margin-bottom:.2em}h2{border-bottom:2px solid #4477aa;padding-bottom:.2em;margin-top:1.6em}\
.sub{color:#666;margin-top:0}table{border-collapse:collapse;margin:.5em 0}\
td,th{border:1px solid #ccc;padding:.25em .6em;text-align:right}th{background:#f1f4f8}\
td:first-child,th:first-child{text-align:left}.cards{display:flex;flex-wrap:wrap;gap:.8em}\
.card{border:1px solid #ddd;border-radius:6px;padding:.5em 1em;min-width:7em;background:#fafbfc}\
.card b{display:block;font-size:1.5em}.card span{color:#666;font-size:.85em}\
.grid{display:grid;grid-template-columns:repeat(auto-fill,minmax(14em,1fr));gap:.6em}\
figure{margin:0}figure img{width:100%;border:1px solid #ddd;image-rendering:pixelated;background:#000}\
figcaption{font-size:.85em;color:#555}.plots{display:grid;grid-template-columns:repeat(auto-fill,minmax(30em,1fr));gap:1em}\
svg.plot{width:100%;height:auto;border:1px solid #ddd}.state-executed{color:#228833}.state-cached{color:#4477aa}\
.state-failed,.state-blocked{color:#cc3311}.view{margin-bottom:1.2em}.wide img{max-width:40em}";

fn num(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "—".to_string(), |x| format!("{x:.digits$}"))
}

/// A table cell carrying a metrics.json number exactly.
fn metric_cell(key: &str, v: Option<f64>, digits: usize) -> String {
    match v {
        Some(x) => format!("<td data-key=\"{key}\" data-value=\"{x}\">{x:.digits$}</td>"),
        None => format!("<td data-key=\"{key}\" data-value=\"null\">—</td>"),
    }
}

fn count_cell(key: &str, v: Option<u64>) -> String {
    match v {
        Some(x) => format!(
            "<td data-key=\"{key}\" data-value=\"{x}\">{}</td>",
            group(x)
        ),
        None => format!("<td data-key=\"{key}\" data-value=\"null\">—</td>"),
    }
}

/// `1234567` → `1 234 567` (thin spaces), readable without ambiguity.
pub fn group(n: u64) -> String {
    let s = n.to_string();
    let mut out = String::new();
    for (i, c) in s.chars().enumerate() {
        if i > 0 && (s.len() - i).is_multiple_of(3) {
            out.push('\u{2009}');
        }
        out.push(c);
    }
    out
}

fn bytes(n: u64) -> String {
    let n = n as f64;
    if n >= 1e9 {
        format!("{:.2} GB", n / 1e9)
    } else if n >= 1e6 {
        format!("{:.1} MB", n / 1e6)
    } else {
        format!("{:.1} kB", n / 1e3)
    }
}

fn figure(h: &mut String, p: &Picture) {
    let _ = writeln!(
        h,
        "<figure><img src=\"{}\" alt=\"{c}\"><figcaption>{c}</figcaption></figure>",
        escape(&p.path),
        c = escape(&p.caption)
    );
}

fn card(h: &mut String, value: &str, label: &str) {
    let _ = write!(
        h,
        "<div class=\"card\"><b>{value}</b><span>{}</span></div>",
        escape(label)
    );
}

/// The page: a header, then each section that has content, in reading
/// order.
pub fn render_html(r: &Report) -> String {
    let mut h = String::new();
    page_header(&mut h, r);
    summary_section(&mut h, r);
    if let Some(sfm) = &r.sfm {
        sfm_section(&mut h, sfm);
    }
    metrics_section(&mut h, r);
    views_section(&mut h, r);
    if let Some(s) = &r.splats {
        splat_viewer::section_html(&mut h, s);
    }
    training_section(&mut h, r);
    pruning_and_partition_section(&mut h, r);
    if let Some(seams) = &r.metrics.seams {
        seams_section(&mut h, seams, r.metrics.views.len());
    }
    if let Some(mesh) = &r.mesh {
        mesh_section(&mut h, mesh);
    }
    files_and_notes(&mut h, r);
    h.push_str("</body></html>\n");
    h
}

/// Document head, title and the run's one-line context.
fn page_header(h: &mut String, r: &Report) {
    let _ = write!(
        h,
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\
         <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\
         <title>{t}</title>\n<style>{STYLE}</style></head><body>\n<h1>{t}</h1>\n",
        t = escape(&r.title)
    );
    let mut sub = Vec::new();
    if let Some(d) = &r.dataset {
        sub.push(format!("dataset <b>{}</b>", escape(d)));
    }
    if let Some(run) = &r.run {
        sub.push(format!(
            "run <code>{}</code> ({})",
            escape(&run.run_id),
            escape(&run.status)
        ));
    }
    if !sub.is_empty() {
        let _ = writeln!(h, "<p class=\"sub\">{}</p>", sub.join(" · "));
    }
    if let Some(g) = &r.geometry_supervision {
        let _ = writeln!(
            h,
            "<p id=\"geometry-supervision\">Geometry terms: {}</p>",
            escape(g)
        );
    }
}

/// Headline numbers, the stages of the run and the Gaussian counts.
fn summary_section(h: &mut String, r: &Report) {
    let m = &r.metrics;
    h.push_str("<h2 id=\"summary\">Summary</h2>\n<div class=\"cards\">");
    card(h, &num(m.psnr, 2), "PSNR (dB) ↑");
    card(h, &num(m.ssim, 3), "SSIM ↑");
    card(h, &num(m.lpips, 3), "LPIPS ↓");
    card(h, &num(m.f1, 3), "mesh F1 ↑");
    card(h, &num(m.f1_over_oracle, 3), "F1 / oracle F1 ↑");
    card(h, &m.num_gaussians.map_or("—".into(), group), "Gaussians");
    card(h, &m.model_bytes.map_or("—".into(), bytes), "model size");
    h.push_str("</div>\n");
    if let Some(run) = &r.run {
        let _ = writeln!(
            h,
            "<p>Command: <code>{}</code></p>\n<table id=\"stages\"><tr><th>stage</th><th>state</th>\
             <th>wall time (s)</th><th>peak memory (MiB)</th><th>measured in run</th></tr>",
            escape(&run.command)
        );
        for j in &run.jobs {
            let _ = writeln!(
                h,
                "<tr><td>{}</td><td class=\"state-{s}\">{s}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
                escape(&j.label),
                num(j.wall_s, 1),
                j.peak_rss_kib
                    .map_or("—".into(), |k| format!("{:.0}", k as f64 / 1024.0)),
                j.measured_in.as_deref().map_or("this run".into(), escape),
                s = escape(&j.state),
            );
        }
        h.push_str("</table>\n");
    }
    if !r.gaussians.is_empty() {
        h.push_str("<table id=\"gaussians\"><tr><th>after</th><th>#Gaussians</th></tr>\n");
        for (stage, n) in &r.gaussians {
            let _ = writeln!(
                h,
                "<tr><td>{}</td><td>{}</td></tr>",
                escape(stage),
                group(*n)
            );
        }
        h.push_str("</table>\n");
    }
}

/// Rendering metrics per test view and the geometry/size table.
fn metrics_section(h: &mut String, r: &Report) {
    let m = &r.metrics;
    h.push_str("<h2 id=\"metrics\">Metrics</h2>\n<h3>Rendering (test views)</h3>\n");
    h.push_str("<table id=\"rendering\"><tr><th>view</th><th>PSNR ↑</th><th>SSIM ↑</th><th>LPIPS ↓</th></tr>\n");
    let _ = writeln!(
        h,
        "<tr data-view=\"\"><td><b>mean</b></td>{}{}{}</tr>",
        metric_cell("psnr", m.psnr, 2),
        metric_cell("ssim", m.ssim, 4),
        metric_cell("lpips", m.lpips, 4)
    );
    for v in &m.views {
        let _ = writeln!(
            h,
            "<tr data-view=\"{n}\"><td>{n}</td>{}{}{}</tr>",
            metric_cell("psnr", v.psnr, 2),
            metric_cell("ssim", v.ssim, 4),
            metric_cell("lpips", v.lpips, 4),
            n = escape(&v.name)
        );
    }
    h.push_str("</table>\n<h3>Geometry and size</h3>\n<table id=\"geometry\"><tr><th></th><th>precision ↑</th>\
                <th>recall ↑</th><th>F1 ↑</th><th>F1 / oracle ↑</th><th>dTau</th><th>#Gaussians</th><th>model bytes</th></tr>\n");
    let _ = writeln!(
        h,
        "<tr data-view=\"\"><td>model and mesh</td>{}{}{}{}{}{}{}</tr>",
        metric_cell("precision", m.precision, 4),
        metric_cell("recall", m.recall, 4),
        metric_cell("f1", m.f1, 4),
        metric_cell("f1_over_oracle", m.f1_over_oracle, 4),
        metric_cell("dtau", m.dtau, 4),
        count_cell("num_gaussians", m.num_gaussians),
        count_cell("model_bytes", m.model_bytes),
    );
    // The same extraction and scoring on the GT depth of the same views:
    // what the protocol allows (docs/pipeline.md#metrics).
    let _ = writeln!(
        h,
        "<tr data-view=\"\" id=\"oracle\"><td>oracle (GT depth, same extraction)</td>{}{}{}<td></td>{}<td></td><td></td></tr>\n</table>",
        metric_cell("precision_oracle", m.precision_oracle, 4),
        metric_cell("recall_oracle", m.recall_oracle, 4),
        metric_cell("f1_oracle", m.f1_oracle, 4),
        metric_cell("dtau", m.dtau, 4),
    );
    if !m.notes.is_empty() {
        h.push_str("<ul class=\"notes\">\n");
        for n in &m.notes {
            let _ = writeln!(h, "<li>{}</li>", escape(n));
        }
        h.push_str("</ul>\n");
    }
}

/// Each test view's pictures under its scores.
fn views_section(h: &mut String, r: &Report) {
    let m = &r.metrics;
    if !r.views.is_empty() {
        h.push_str("<h2 id=\"views\">Test views</h2>\n");
        for panel in &r.views {
            let scores = m.views.iter().find(|v| v.name == panel.name);
            let _ = write!(
                h,
                "<div class=\"view\" data-view=\"{}\"><h3>{}</h3>",
                escape(&panel.name),
                escape(&panel.name)
            );
            if let Some(s) = scores {
                let _ = write!(
                    h,
                    "<p>PSNR <span data-key=\"psnr\" data-value=\"{}\">{}</span> dB · SSIM \
                     <span data-key=\"ssim\" data-value=\"{}\">{}</span> · LPIPS \
                     <span data-key=\"lpips\" data-value=\"{}\">{}</span></p>",
                    s.psnr.map_or("null".into(), |x| x.to_string()),
                    num(s.psnr, 2),
                    s.ssim.map_or("null".into(), |x| x.to_string()),
                    num(s.ssim, 4),
                    s.lpips.map_or("null".into(), |x| x.to_string()),
                    num(s.lpips, 4),
                );
            }
            h.push_str("<div class=\"grid\">\n");
            for p in &panel.pictures {
                figure(h, p);
            }
            h.push_str("</div></div>\n");
        }
    }
}

/// The loss and PSNR curves.
fn training_section(h: &mut String, r: &Report) {
    if !r.curves.is_empty() {
        h.push_str("<h2 id=\"training\">Training</h2>\n<div class=\"plots\">\n");
        for svg in &r.curves {
            h.push_str("<div>");
            h.push_str(svg);
            h.push_str("</div>\n");
        }
        h.push_str("</div>\n");
    }
}

/// What SAGP pruned and how the model was partitioned.
fn pruning_and_partition_section(h: &mut String, r: &Report) {
    if r.partition.is_some() || r.sagp.is_some() {
        h.push_str("<h2 id=\"partition\">Pruning and partition</h2>\n");
    }
    if let Some(s) = &r.sagp {
        let pruned = s.before.saturating_sub(s.after);
        let _ = writeln!(
            h,
            "<h3>SAGP</h3><p id=\"sagp\">{} pruned <b>{}</b> of {} Gaussians ({:.1} %), <b>{}</b> left.</p>",
            escape(&s.method),
            group(pruned),
            group(s.before),
            100.0 * pruned as f64 / s.before.max(1) as f64,
            group(s.after)
        );
        if let Some(p) = &s.histogram {
            h.push_str("<div class=\"wide\">");
            figure(h, p);
            h.push_str("</div>\n");
        }
    }
    if let Some(p) = &r.partition {
        h.push_str("<h3>Blocks</h3>\n");
        if let Some(pic) = &p.picture {
            h.push_str("<div class=\"wide\">");
            figure(h, pic);
            h.push_str("</div>\n");
        }
        if !p.blocks.is_empty() {
            h.push_str(
                "<table id=\"blocks\"><tr><th>block</th><th>owned</th><th>shared</th><th>views</th>\
                        <th>refined</th><th>#Gaussians after refine</th></tr>\n",
            );
            for b in &p.blocks {
                let _ = writeln!(
                    h,
                    "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
                    b.index,
                    group(b.owned as u64),
                    group(b.shared as u64),
                    b.views,
                    if b.refined { "yes" } else { "no (coarse kept)" },
                    b.gaussians_after.map_or("—".into(), group)
                );
            }
            h.push_str("</table>\n");
        }
    }
}

/// The mesh's size, previews and interactive viewer.
fn mesh_section(h: &mut String, mesh: &MeshSection) {
    h.push_str("<h2 id=\"mesh\">Mesh</h2>\n");
    let _ = writeln!(
        h,
        "<p>{} vertices, {} triangles.</p>",
        mesh.vertices.map_or("—".into(), group),
        mesh.triangles.map_or("—".into(), group)
    );
    if !mesh.previews.is_empty() {
        h.push_str("<div class=\"grid\">\n");
        for p in &mesh.previews {
            figure(h, p);
        }
        h.push_str("</div>\n");
    }
    if let Some(data) = &mesh.viewer_data {
        let _ = writeln!(
            h,
            "<h3>Viewer</h3><p>Drag to turn, scroll to zoom ({} triangles, simplified).</p>\n\
             <canvas id=\"mesh-viewer\" width=\"640\" height=\"480\" \
             style=\"border:1px solid #ddd;touch-action:none;cursor:grab\"></canvas>\n\
             <script src=\"{}\"></script>\n<script>{VIEWER_JS}</script>",
            mesh.viewer_triangles.map_or("—".into(), group),
            escape(data)
        );
    }
}

/// Links to the run's files and the notes gathered on the way.
fn files_and_notes(h: &mut String, r: &Report) {
    if !r.files.is_empty() {
        h.push_str("<h2 id=\"files\">Files</h2>\n<ul>\n");
        for (path, label) in &r.files {
            let _ = writeln!(
                h,
                "<li><a href=\"{}\">{}</a></li>",
                escape(path),
                escape(label)
            );
        }
        h.push_str("</ul>\n");
    }
    if !r.notes.is_empty() {
        h.push_str("<h2 id=\"notes\">Notes</h2>\n<ul>\n");
        for n in &r.notes {
            let _ = writeln!(h, "<li>{}</li>", escape(n));
        }
        h.push_str("</ul>\n");
    }
}

/// The SfM summary (`sfm.json`); its numbers carry `data-key` and an exact
/// `data-value` like the metrics.
fn sfm_section(h: &mut String, s: &SfmSummary) {
    let _ = writeln!(
        h,
        "<h2 id=\"sfm\">Structure from motion</h2>\n<p>{} · {} matching.</p>\n\
         <table id=\"sfm-summary\"><tr><th>photos registered</th><th>photos given</th><th>points</th>\
         <th>observations</th><th>mean reprojection error (px)</th><th>mean track length</th></tr>\n<tr>{}{}{}{}{}{}</tr>\n</table>",
        escape(&s.colmap_version),
        escape(&s.matcher),
        count_cell("images_registered", Some(s.images_registered as u64)),
        count_cell("images_given", Some(s.images_given as u64)),
        count_cell("points", Some(s.points as u64)),
        count_cell("observations", Some(s.observations as u64)),
        metric_cell(
            "mean_reprojection_error_px",
            Some(s.mean_reprojection_error_px),
            3
        ),
        metric_cell("mean_track_length", Some(s.mean_track_length), 2),
    );
    if !s.left_out.is_empty() {
        let _ = writeln!(
            h,
            "<p>Not registered ({}): {}.</p>",
            s.left_out.len(),
            escape(&s.left_out.join(", "))
        );
    }
    for (i, m) in s.other_models.iter().enumerate() {
        let _ = writeln!(
            h,
            "<p>Disconnected model {} ({} photos, not used): {}.</p>",
            i + 1,
            m.images_registered,
            escape(&m.images.join(", "))
        );
    }
}

/// The mesh viewer: a software z-buffer on a 2D canvas (no WebGL, so it
/// also draws in a headless browser without a GPU), fed by the script
/// asset of [`mesh_viewer_data`].
const VIEWER_JS: &str = r#"(function(){
const M=window.URBANGS_MESH,cv=document.getElementById('mesh-viewer');
if(!M||!cv)return;
function bytes(s){const b=atob(s),u=new Uint8Array(b.length);for(let i=0;i<b.length;i++)u[i]=b.charCodeAt(i);return u;}
const q=new Uint16Array(bytes(M.pos).buffer),col=bytes(M.col),idx=new Uint32Array(bytes(M.idx).buffer);
const n=q.length/3,P=new Float32Array(3*n);
const ctr=[0,1,2].map(k=>(M.lo[k]+M.hi[k])/2);
let rad=0;for(let k=0;k<3;k++)rad+=Math.pow((M.hi[k]-M.lo[k])/2,2);rad=Math.max(Math.sqrt(rad),1e-6);
for(let i=0;i<n;i++)for(let k=0;k<3;k++)P[3*i+k]=M.lo[k]+(M.hi[k]-M.lo[k])*q[3*i+k]/65535-ctr[k];
const dot=(a,b)=>a[0]*b[0]+a[1]*b[1]+a[2]*b[2];
const cross=(a,b)=>[a[1]*b[2]-a[2]*b[1],a[2]*b[0]-a[0]*b[2],a[0]*b[1]-a[1]*b[0]];
const unit=a=>{const l=Math.sqrt(dot(a,a))||1;return[a[0]/l,a[1]/l,a[2]/l];};
const up=unit(M.up),e1=unit(cross(up,Math.abs(up[0])<0.9?[1,0,0]:[0,1,0])),e2=cross(up,e1);
const ctx=cv.getContext('2d'),W=cv.width,H=cv.height,img=ctx.createImageData(W,H),zb=new Float32Array(W*H);
const fpx=0.5*W/Math.tan(Math.PI/6),sx=new Float32Array(n),sy=new Float32Array(n),sz=new Float32Array(n);
let az=0.8,el=0.6,zoom=1,queued=false;
function draw(){
queued=false;
const ce=Math.cos(el),d=[0,1,2].map(k=>ce*(Math.cos(az)*e1[k]+Math.sin(az)*e2[k])+Math.sin(el)*up[k]);
const f=[-d[0],-d[1],-d[2]],right=unit(cross(f,up)),down=cross(f,right);
const dist=rad/Math.sin(Math.atan(0.5*Math.min(W,H)/fpx))/zoom;
for(let i=0;i<n;i++){const v=[P[3*i],P[3*i+1],P[3*i+2]],z=dot(v,f)+dist;sz[i]=z;
sx[i]=W/2+fpx*dot(v,right)/z;sy[i]=H/2+fpx*dot(v,down)/z;}
const px=img.data;px.fill(255);zb.fill(Infinity);
for(let t=0;t<idx.length;t+=3){
const a=idx[t],b=idx[t+1],c=idx[t+2];
if(sz[a]<=1e-6||sz[b]<=1e-6||sz[c]<=1e-6)continue;
const area=(sx[b]-sx[a])*(sy[c]-sy[a])-(sy[b]-sy[a])*(sx[c]-sx[a]);
if(Math.abs(area)<1e-9)continue;
const u=[P[3*b]-P[3*a],P[3*b+1]-P[3*a+1],P[3*b+2]-P[3*a+2]],w=[P[3*c]-P[3*a],P[3*c+1]-P[3*a+1],P[3*c+2]-P[3*a+2]];
const nn=unit(cross(u,w)),shade=0.25+0.75*Math.abs(dot(nn,f));
const rgb=[0,1,2].map(k=>shade*(col[3*a+k]+col[3*b+k]+col[3*c+k])/3);
const x0=Math.max(0,Math.floor(Math.min(sx[a],sx[b],sx[c]))),x1=Math.min(W-1,Math.ceil(Math.max(sx[a],sx[b],sx[c])));
const y0=Math.max(0,Math.floor(Math.min(sy[a],sy[b],sy[c]))),y1=Math.min(H-1,Math.ceil(Math.max(sy[a],sy[b],sy[c])));
for(let y=y0;y<=y1;y++)for(let x=x0;x<=x1;x++){
const qx=x+0.5,qy=y+0.5;
const l0=((sx[c]-sx[b])*(qy-sy[b])-(sy[c]-sy[b])*(qx-sx[b]))/area;
const l1=((sx[a]-sx[c])*(qy-sy[c])-(sy[a]-sy[c])*(qx-sx[c]))/area;
const l2=1-l0-l1;if(l0<0||l1<0||l2<0)continue;
const z=1/(l0/sz[a]+l1/sz[b]+l2/sz[c]),p=y*W+x;if(z>=zb[p])continue;zb[p]=z;
px[4*p]=rgb[0];px[4*p+1]=rgb[1];px[4*p+2]=rgb[2];px[4*p+3]=255;}}
ctx.putImageData(img,0,0);}
function later(){if(!queued){queued=true;requestAnimationFrame(draw);}}
let drag=null;
cv.addEventListener('pointerdown',e=>{drag=[e.clientX,e.clientY];cv.setPointerCapture(e.pointerId);});
cv.addEventListener('pointerup',()=>{drag=null;});
cv.addEventListener('pointermove',e=>{if(!drag)return;az-=0.01*(e.clientX-drag[0]);
el=Math.max(-1.5,Math.min(1.5,el+0.01*(e.clientY-drag[1])));drag=[e.clientX,e.clientY];later();});
cv.addEventListener('wheel',e=>{e.preventDefault();zoom=Math.max(0.2,Math.min(20,zoom*Math.exp(-0.001*e.deltaY)));later();},{passive:false});
draw();})();"#;

/// The seamlessness check: band vs away PSNR of the merged model and, when
/// measured, of the never-partitioned reference on the same pixels.
fn seams_section(h: &mut String, s: &Seams, test_views: usize) {
    let _ = writeln!(
        h,
        "<h3>Seams</h3><p>PSNR within {:.1} % of the image width of a projected block boundary (band) vs the \
         rest of the surface (away), over the {} of {} test views that straddle a boundary ({} depth).</p>",
        100.0 * s.band_fraction,
        s.views.len(),
        test_views,
        escape(&s.depth)
    );
    h.push_str("<table id=\"seams\"><tr><th>model</th><th>PSNR band</th><th>PSNR away</th></tr>\n");
    let _ = writeln!(
        h,
        "<tr data-view=\"\"><td>merged</td>{}{}</tr>",
        metric_cell("seams.psnr_band", s.psnr_band, 2),
        metric_cell("seams.psnr_away", s.psnr_away, 2)
    );
    if let Some(r) = s.reference {
        let _ = writeln!(
            h,
            "<tr data-view=\"\"><td>reference (never partitioned), same pixels</td>{}{}</tr>",
            metric_cell("seams.reference.psnr_band", Some(r.psnr_band), 2),
            metric_cell("seams.reference.psnr_away", Some(r.psnr_away), 2)
        );
    }
    h.push_str("</table>\n");
    if let Some(d) = s.excess_deficit() {
        let _ = writeln!(
            h,
            "<p>The band trails the rest by <b>{d:+.2} dB</b> beyond what it does on the reference \
             (positive: a seam).</p>"
        );
    }
}

/// Standard base64 (RFC 4648, with padding): how binary buffers travel
/// inside a script asset that opens from disk.
pub fn base64(bytes: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for c in bytes.chunks(3) {
        let v = ((c[0] as u32) << 16)
            | ((*c.get(1).unwrap_or(&0) as u32) << 8)
            | (*c.get(2).unwrap_or(&0) as u32);
        for (i, shift) in [18, 12, 6, 0].into_iter().enumerate() {
            if i <= c.len() {
                out.push(A[((v >> shift) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

/// The viewer's script asset: `window.URBANGS_MESH = {lo, hi, up, pos, col,
/// idx}` with positions quantised to `u16` over the bounding box, `u8`
/// colours and `u32` indices, each little-endian and base64-encoded.
pub fn mesh_viewer_data(mesh: &urbangs_engine::mesh::TriangleMesh, up: [f64; 3]) -> String {
    let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
    for p in &mesh.positions {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    if mesh.positions.is_empty() {
        (lo, hi) = ([0.0; 3], [1.0; 3]);
    }
    let mut pos = Vec::with_capacity(mesh.positions.len() * 6);
    for p in &mesh.positions {
        for k in 0..3 {
            let span = (hi[k] - lo[k]).max(1e-12);
            let v = ((p[k] - lo[k]) / span * 65535.0)
                .round()
                .clamp(0.0, 65535.0) as u16;
            pos.extend_from_slice(&v.to_le_bytes());
        }
    }
    let col: Vec<u8> = (0..mesh.positions.len())
        .flat_map(|i| {
            mesh.colors
                .get(i)
                .copied()
                .unwrap_or([0.8; 3])
                .map(urbangs_engine::image::quantise)
        })
        .collect();
    let idx: Vec<u8> = mesh
        .triangles
        .iter()
        .flatten()
        .flat_map(|i| i.to_le_bytes())
        .collect();
    format!(
        "window.URBANGS_MESH={{\"lo\":{lo:?},\"hi\":{hi:?},\"up\":{up:?},\"pos\":\"{}\",\"col\":\"{}\",\"idx\":\"{}\"}};\n",
        base64(&pos),
        base64(&col),
        base64(&idx)
    )
}

/// Every `src`/`href` target of the page, for checking that assets exist.
pub fn referenced_assets(html: &str) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for attr in ["src=\"", "href=\""] {
        let mut rest = html;
        while let Some(i) = rest.find(attr) {
            rest = &rest[i + attr.len()..];
            if let Some(end) = rest.find('"') {
                out.push(PathBuf::from(rest[..end].replace("&amp;", "&")));
                rest = &rest[end..];
            }
        }
    }
    out
}

/// Puts `src` at `<report>/assets/<name>` and returns the relative path: a
/// hard link where the filesystem allows (published artifacts never change,
/// and a mesh need not take its space twice), else a copy.
pub fn add_asset(report_dir: &Path, src: &Path, name: &str) -> std::io::Result<String> {
    let dst = report_dir.join(ASSETS_DIR).join(name);
    if let Some(parent) = dst.parent() {
        std::fs::create_dir_all(parent)?;
    }
    if std::fs::hard_link(src, &dst).is_ok() {
        return Ok(format!("{ASSETS_DIR}/{name}"));
    }
    std::fs::copy(src, &dst).map_err(|e| {
        std::io::Error::new(
            e.kind(),
            format!("copying {} to {}: {e}", src.display(), dst.display()),
        )
    })?;
    Ok(format!("{ASSETS_DIR}/{name}"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use urbangs_artifacts::metrics::ViewMetrics;

    #[test]
    fn page_carries_the_metrics_exactly_and_escapes_names() {
        let m = Metrics::from_views(vec![ViewMetrics {
            name: "a<b>.png".into(),
            psnr: Some(25.123_456_789_012_34),
            ssim: Some(0.8),
            lpips: None,
        }]);
        let r = Report {
            title: "run".into(),
            metrics: m,
            views: vec![ViewPanel {
                name: "a<b>.png".into(),
                pictures: vec![Picture {
                    path: "assets/views/a_gt.png".into(),
                    caption: "ground truth".into(),
                }],
            }],
            partition: Some(PartitionSection {
                picture: Some(Picture {
                    path: "assets/partition.png".into(),
                    caption: "partition".into(),
                }),
                blocks: vec![],
            }),
            ..Default::default()
        };
        let html = render_html(&r);
        assert!(html.contains("data-key=\"psnr\" data-value=\"25.12345678901234\">25.12<"));
        assert!(html.contains("data-key=\"lpips\" data-value=\"null\">—<"));
        assert!(html.contains("a&lt;b&gt;.png"));
        assert!(!html.contains("http"), "nothing from the network");
        assert_eq!(
            referenced_assets(&html),
            vec![
                PathBuf::from("assets/views/a_gt.png"),
                PathBuf::from("assets/partition.png")
            ]
        );
    }

    #[test]
    fn sfm_summary_is_shown_exactly_with_the_photos_left_out() {
        let sfm = SfmSummary {
            colmap_version: "COLMAP 3.8 (x)".into(),
            matcher: "exhaustive".into(),
            cameras: 1,
            images_given: 13,
            images_registered: 12,
            points: 6519,
            observations: 42270,
            mean_reprojection_error_px: 0.4629119594170108,
            mean_track_length: 6.484123331799355,
            left_out: vec!["z<1>.jpg".into()],
            other_models: vec![],
        };
        let without = render_html(&Report::default());
        assert!(!without.contains("id=\"sfm\""));
        let html = render_html(&Report {
            sfm: Some(sfm),
            ..Default::default()
        });
        for (key, value) in [
            ("images_registered", "12"),
            ("images_given", "13"),
            ("points", "6519"),
            ("mean_reprojection_error_px", "0.4629119594170108"),
            ("mean_track_length", "6.484123331799355"),
        ] {
            assert!(
                html.contains(&format!("data-key=\"{key}\" data-value=\"{value}\"")),
                "{key}"
            );
        }
        assert!(html.contains("COLMAP 3.8 (x) · exhaustive matching"));
        assert!(html.contains("Not registered (1): z&lt;1&gt;.jpg."));
    }

    #[test]
    fn base64_known_answers() {
        assert_eq!(base64(b""), "");
        assert_eq!(base64(b"f"), "Zg==");
        assert_eq!(base64(b"fo"), "Zm8=");
        assert_eq!(base64(b"foo"), "Zm9v");
        assert_eq!(base64(b"foobar"), "Zm9vYmFy");
        assert_eq!(base64(&[255, 0, 128]), "/wCA");
    }

    #[test]
    fn grouping_digits() {
        assert_eq!(group(7), "7");
        assert_eq!(group(1234), "1\u{2009}234");
        assert_eq!(group(1_234_567), "1\u{2009}234\u{2009}567");
    }
}
