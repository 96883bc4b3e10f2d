//! The splat viewer of a model, as the report embeds it and `urbangs view`
//! writes it: the scene's cameras, each Gaussian's owner block from a
//! partition plan, and the model itself go into the viewer's assets
//! ([`crate::report::splat_viewer`]); a standalone page can be
//! written into a fresh folder and served on localhost.

use std::path::{Path, PathBuf};

use crate::report::html::{ASSETS_DIR, mesh_viewer_data};
use crate::report::splat_viewer::{
    self, ViewerCamera, ViewerModel, ViewerSection, standalone_html,
};
use anyhow::{Context, bail};
use glam::DVec3;
use urbangs_artifacts::partition_plan::Plan;
use urbangs_artifacts::ply_mesh::read_ply_mesh;
use urbangs_artifacts::scene::{Scene, Split};
use urbangs_engine::gaussians::Gaussians;
use urbangs_engine::mesh::preview::simplify;

/// Size limit of the viewer's model data (MB); the `small` city's merged
/// model at SH degree 3 takes about 20.
pub const DEFAULT_MAX_MB: f64 = 32.0;
/// Highest SH degree the viewer gets by default: all the renderer uses.
pub const DEFAULT_SH_DEGREE: u32 = 3;
/// Triangles of the simplified mesh `urbangs view --mesh` shows.
pub const VIEW_MESH_TRIANGLES: usize = 20000;
/// Where the mesh data goes (the report's mesh section writes the same).
pub const MESH_DATA_ASSET: &str = "mesh/viewer-data.js";
/// The standalone page.
pub const PAGE_FILE: &str = "index.html";

/// How the viewer is built.
#[derive(Clone, Debug)]
pub struct ViewerOptions {
    pub max_mb: f64,
    pub sh_degree: u32,
    pub background: [f32; 3],
}

/// Every view of the scene, in scene order.
pub fn viewer_cameras(scene: &Scene) -> Vec<ViewerCamera> {
    scene
        .views()
        .iter()
        .map(|v| ViewerCamera {
            name: v.name.clone(),
            split: match v.split {
                Split::Train => "train",
                Split::Test => "test",
            }
            .into(),
            camera: v.camera,
        })
        .collect()
}

/// The block of the plan's layout each Gaussian's mean falls in (the
/// ownership rule the merge applies).
pub fn owner_blocks(plan: &Plan, g: &Gaussians) -> Vec<u32> {
    (0..g.len())
        .map(|i| {
            plan.layout
                .block_of(DVec3::from_array(g.mean(i).map(f64::from))) as u32
        })
        .collect()
}

/// Writes the viewer's assets under `dir/assets/` and returns its section
/// (`mesh_data`: the report-relative mesh viewer data, when there is one).
pub fn write_viewer(
    dir: &Path,
    g: &Gaussians,
    scene: Option<&Scene>,
    plan: Option<&Plan>,
    mesh_data: Option<String>,
    opts: &ViewerOptions,
) -> anyhow::Result<ViewerSection> {
    if !(opts.max_mb > 0.0 && opts.max_mb.is_finite()) {
        bail!(
            "the viewer's size limit must be a positive number of MB, not {}",
            opts.max_mb
        );
    }
    let blocks = plan.map(|p| owner_blocks(p, g));
    let cameras = scene.map(viewer_cameras).unwrap_or_default();
    let data = splat_viewer::encode(&ViewerModel {
        gaussians: g,
        blocks: blocks.as_deref(),
        cameras: cameras.clone(),
        up: scene.map_or([0.0, 0.0, 1.0], |s| s.info.up),
        background: opts.background,
        max_bytes: (opts.max_mb * 1e6) as u64,
        max_sh_degree: opts.sh_degree,
    })
    .map_err(anyhow::Error::msg)
    .context("encoding the model for the viewer")?;
    Ok(splat_viewer::write_assets(dir, &data, &cameras, mesh_data)?)
}

/// Writes the simplified mesh of a mesh artifact as the viewer's mesh data
/// and returns its page-relative path.
pub fn write_mesh_data(dir: &Path, mesh_dir: &Path, up: [f64; 3]) -> anyhow::Result<String> {
    let ply = mesh_dir.join(urbangs_artifacts::mesh::PLY_FILE);
    let mesh =
        read_ply_mesh(&ply).with_context(|| format!("reading the mesh {}", ply.display()))?;
    let path = dir.join(ASSETS_DIR).join(MESH_DATA_ASSET);
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent)?;
    }
    let small = simplify(&mesh, VIEW_MESH_TRIANGLES);
    std::fs::write(&path, mesh_viewer_data(&small, up))
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(format!("{ASSETS_DIR}/{MESH_DATA_ASSET}"))
}

/// The folder a standalone page goes to: `out` when given (created, or an
/// existing empty folder: the page never overwrites files it did not
/// write), else a fresh temporary folder that is kept.
pub fn page_dir(out: Option<&Path>) -> anyhow::Result<PathBuf> {
    let Some(out) = out else {
        let dir = tempfile::Builder::new()
            .prefix("urbangs-view-")
            .tempdir()
            .context("creating a temporary folder for the page")?;
        return Ok(dir.keep());
    };
    if out.exists() {
        let mut entries = std::fs::read_dir(out)
            .with_context(|| format!("--out {} is not a readable folder", out.display()))?;
        if entries.next().is_some() {
            bail!(
                "--out {} is not empty; give a new or empty folder",
                out.display()
            );
        }
    } else {
        std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    }
    Ok(out.to_path_buf())
}

/// Writes the standalone page last, so a page that exists is complete.
pub fn write_page(dir: &Path, title: &str, section: &ViewerSection) -> anyhow::Result<PathBuf> {
    let path = dir.join(PAGE_FILE);
    let tmp = dir.join(format!(".{PAGE_FILE}.partial"));
    std::fs::write(&tmp, standalone_html(title, section))
        .with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, &path).with_context(|| format!("writing {}", path.display()))?;
    Ok(path)
}

fn content_type(path: &Path) -> &'static str {
    match path.extension().and_then(|e| e.to_str()) {
        Some("html") => "text/html; charset=utf-8",
        Some("js") => "text/javascript; charset=utf-8",
        Some("png") => "image/png",
        Some("svg") => "image/svg+xml",
        Some("glb") => "model/gltf-binary",
        _ => "application/octet-stream",
    }
}

/// The file under `root` a request path names, if it is one (no `..`, no
/// links out of the folder).
fn resolve(root: &Path, url: &str) -> Option<PathBuf> {
    let rel = url.split(['?', '#']).next()?.trim_start_matches('/');
    let rel = if rel.is_empty() { PAGE_FILE } else { rel };
    if rel.split('/').any(|c| c == ".." || c.is_empty()) {
        return None;
    }
    let path = root.join(rel).canonicalize().ok()?;
    (path.starts_with(root) && path.is_file()).then_some(path)
}

/// Serves `dir` on `127.0.0.1:port` (0: any free port) until the process
/// ends; `started` gets the bound address first.
pub fn serve(
    dir: &Path,
    port: u16,
    started: impl FnOnce(std::net::SocketAddr),
) -> anyhow::Result<()> {
    let root = dir
        .canonicalize()
        .with_context(|| format!("serving {}", dir.display()))?;
    let server = tiny_http::Server::http(("127.0.0.1", port))
        .map_err(|e| anyhow::anyhow!("cannot listen on 127.0.0.1:{port}: {e}"))?;
    let addr = server
        .server_addr()
        .to_ip()
        .context("the server has no IP address")?;
    started(addr);
    for request in server.incoming_requests() {
        let found = (*request.method() == tiny_http::Method::Get)
            .then(|| resolve(&root, request.url()))
            .flatten();
        let response = match found.and_then(|p| Some((std::fs::File::open(&p).ok()?, p))) {
            Some((file, path)) => {
                let header = tiny_http::Header::from_bytes("Content-Type", content_type(&path))
                    .expect("a valid header");
                // A plain Content-Length: the files are read whole anyway.
                tiny_http::Response::from_file(file)
                    .with_header(header)
                    .with_chunked_threshold(usize::MAX)
                    .boxed()
            }
            None => tiny_http::Response::from_string("not found")
                .with_status_code(404)
                .boxed(),
        };
        // A client that went away is its own business, not the server's.
        let _ = request.respond(response);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_stay_inside_the_folder() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().canonicalize().unwrap();
        std::fs::create_dir_all(root.join("assets")).unwrap();
        std::fs::write(root.join(PAGE_FILE), "x").unwrap();
        std::fs::write(root.join("assets/a.js"), "x").unwrap();
        assert_eq!(resolve(&root, "/"), Some(root.join(PAGE_FILE)));
        assert_eq!(
            resolve(&root, "/assets/a.js?v=1"),
            Some(root.join("assets/a.js"))
        );
        assert_eq!(resolve(&root, "/assets/../index.html"), None);
        assert_eq!(resolve(&root, "/../etc/passwd"), None);
        assert_eq!(resolve(&root, "/assets"), None, "folders are not served");
        assert_eq!(resolve(&root, "/missing.js"), None);
    }

    #[test]
    fn an_existing_folder_must_be_empty() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(page_dir(Some(dir.path())).unwrap(), dir.path());
        std::fs::write(dir.path().join("mine.txt"), "keep").unwrap();
        let e = page_dir(Some(dir.path())).unwrap_err().to_string();
        assert!(e.contains("is not empty"), "{e}");
        assert_eq!(
            std::fs::read_to_string(dir.path().join("mine.txt")).unwrap(),
            "keep"
        );
    }
}
