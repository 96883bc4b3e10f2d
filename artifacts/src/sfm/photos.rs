//! The photos of an `images` dataset: every JPEG, PNG or TIFF file under a
//! folder, sub-folders included, named by its path relative to that folder
//! with `/` separators (the names COLMAP gives the images of its model).
//! Hidden files and folders are not photos; symbolic links to files are
//! followed, links to folders are not (a link loop cannot hang the walk).

use std::path::{Path, PathBuf};

use super::SfmError;

/// File extensions (compared without case) that name photos.
pub const PHOTO_EXTENSIONS: [&str; 5] = ["jpg", "jpeg", "png", "tif", "tiff"];

fn is_photo(name: &str) -> bool {
    Path::new(name)
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| PHOTO_EXTENSIONS.iter().any(|x| e.eq_ignore_ascii_case(x)))
}

/// The photos under `root`, relative and sorted by name (byte order).
pub fn find_photos(root: &Path) -> Result<Vec<String>, SfmError> {
    if !root.is_dir() {
        return Err(SfmError::Input(format!(
            "{}: not a folder; an 'images' dataset is a folder of photos ({})",
            root.display(),
            PHOTO_EXTENSIONS.join(", ")
        )));
    }
    let mut out = Vec::new();
    walk(root, "", &mut out)?;
    out.sort();
    Ok(out)
}

fn walk(dir: &Path, prefix: &str, out: &mut Vec<String>) -> Result<(), SfmError> {
    let entries = std::fs::read_dir(dir).map_err(|e| SfmError::io(dir, e))?;
    for entry in entries {
        let entry = entry.map_err(|e| SfmError::io(dir, e))?;
        let path = entry.path();
        let Some(name) = entry.file_name().to_str().map(str::to_owned) else {
            return Err(SfmError::Input(format!(
                "{}: the name is not valid UTF-8; rename it (COLMAP and the image list need text names)",
                path.display()
            )));
        };
        if name.starts_with('.') {
            continue;
        }
        let kind = entry.file_type().map_err(|e| SfmError::io(&path, e))?;
        let rel = format!("{prefix}{name}");
        if kind.is_dir() {
            walk(&path, &format!("{rel}/"), out)?;
        } else if is_photo(&name) && (kind.is_file() || path.is_file()) {
            if name.contains(['\n', '\r']) {
                return Err(SfmError::Input(format!(
                    "{}: the name holds a line break; rename it",
                    path.display()
                )));
            }
            out.push(rel);
        }
    }
    Ok(())
}

/// Copies the photos `names` from `src` into `dst`, keeping the folders.
pub fn copy_photos(src: &Path, names: &[String], dst: &Path) -> Result<(), SfmError> {
    for name in names {
        let (from, to) = (src.join(name), dst.join(name));
        if let Some(parent) = to.parent() {
            std::fs::create_dir_all(parent).map_err(|e| SfmError::io(parent, e))?;
        }
        std::fs::copy(&from, &to).map_err(|e| SfmError::io(&from, e))?;
    }
    Ok(())
}

/// Whether the photo's EXIF carries a GPS latitude and longitude (what
/// COLMAP's spatial matcher needs). Unreadable or absent EXIF is `false`.
pub fn has_gps(path: &Path) -> bool {
    let Ok(file) = std::fs::File::open(path) else {
        return false;
    };
    let mut reader = std::io::BufReader::new(file);
    let Ok(exif) = exif::Reader::new().read_from_container(&mut reader) else {
        return false;
    };
    [exif::Tag::GPSLatitude, exif::Tag::GPSLongitude]
        .iter()
        .all(|&t| exif.get_field(t, exif::In::PRIMARY).is_some())
}

/// The photos among `names` (under `root`) without GPS EXIF.
pub fn without_gps(root: &Path, names: &[String]) -> Vec<PathBuf> {
    names
        .iter()
        .map(|n| root.join(n))
        .filter(|p| !has_gps(p))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn photos_are_found_in_sub_folders_sorted_and_hidden_ones_skipped() {
        let d = tempfile::tempdir().unwrap();
        let root = d.path();
        std::fs::create_dir_all(root.join("b/c")).unwrap();
        std::fs::create_dir_all(root.join(".thumbs")).unwrap();
        for f in [
            "z.JPG",
            "a.png",
            "b/x.tiff",
            "b/c/y.jpeg",
            "notes.txt",
            ".hidden.jpg",
            ".thumbs/t.jpg",
        ] {
            std::fs::write(root.join(f), b"x").unwrap();
        }
        let found = find_photos(root).unwrap();
        assert_eq!(found, ["a.png", "b/c/y.jpeg", "b/x.tiff", "z.JPG"]);

        let out = tempfile::tempdir().unwrap();
        copy_photos(root, &found, out.path()).unwrap();
        assert!(out.path().join("b/c/y.jpeg").is_file());
        assert!(!out.path().join("notes.txt").exists());

        let e = find_photos(&root.join("a.png")).unwrap_err().to_string();
        assert!(e.contains("not a folder"), "{e}");
        // Not a real JPEG, so no EXIF: no GPS.
        assert_eq!(without_gps(root, &found).len(), 4);
    }
}
