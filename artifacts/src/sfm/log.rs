//! COLMAP's log lines that say how far a phase has come. COLMAP prints
//! them for people, so only the few stable forms are read and every other
//! line is left alone:
//!
//! * `Processed file [3/12]` (feature extraction),
//! * `Matching block [1/2, 2/2]` (exhaustive matching, in blocks of images),
//! * `Matching image [5/12]` (sequential and spatial matching),
//! * `Initializing with image pair #6 and #12` and `Registering image #8 (3)`
//!   (mapping: the count in parentheses is the images of the model being
//!   grown).

/// What one log line says about progress.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LogEvent {
    Extracted {
        done: u64,
        total: u64,
    },
    /// Blocks numbered row-major over the `rows × cols` grid of blocks.
    MatchedBlock {
        done: u64,
        total: u64,
    },
    MatchedImage {
        done: u64,
        total: u64,
    },
    /// A model was started from two images.
    Initialized,
    Registered {
        registered: u64,
    },
}

/// `[a/b]` at the start of `s`.
fn fraction(s: &str) -> Option<(u64, u64)> {
    let inner = s.trim().strip_prefix('[')?;
    let (a, rest) = inner.split_once('/')?;
    let b = rest.split([']', ',']).next()?;
    Some((a.trim().parse().ok()?, b.trim().parse().ok()?))
}

pub fn parse_line(line: &str) -> Option<LogEvent> {
    let line = line.trim();
    if let Some(rest) = line.strip_prefix("Processed file") {
        let (done, total) = fraction(rest)?;
        return Some(LogEvent::Extracted { done, total });
    }
    if let Some(rest) = line.strip_prefix("Matching block") {
        let inner = rest.trim().strip_prefix('[')?;
        let (first, second) = inner.split_once(',')?;
        let (row, rows) = fraction(&format!("[{first}]"))?;
        let (col, cols) = fraction(&format!("[{}", second.trim()))?;
        if row == 0 || col == 0 {
            return None;
        }
        return Some(LogEvent::MatchedBlock {
            done: (row - 1) * cols + col,
            total: rows * cols,
        });
    }
    if let Some(rest) = line.strip_prefix("Matching image") {
        let (done, total) = fraction(rest)?;
        return Some(LogEvent::MatchedImage { done, total });
    }
    if line.starts_with("Initializing with image pair") {
        return Some(LogEvent::Initialized);
    }
    if let Some(rest) = line.strip_prefix("Registering image #") {
        let count = rest.split_once('(')?.1.split_once(')')?.0;
        return Some(LogEvent::Registered {
            registered: count.trim().parse().ok()?,
        });
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn progress_lines_are_read_and_others_ignored() {
        assert_eq!(
            parse_line("Processed file [3/12]"),
            Some(LogEvent::Extracted { done: 3, total: 12 })
        );
        assert_eq!(
            parse_line("Matching block [2/3, 1/3] in 4.2s"),
            Some(LogEvent::MatchedBlock { done: 4, total: 9 })
        );
        assert_eq!(
            parse_line("Matching block [1/1, 1/1] in 66.980s"),
            Some(LogEvent::MatchedBlock { done: 1, total: 1 })
        );
        assert_eq!(
            parse_line("Matching image [5/40] in 0.3s"),
            Some(LogEvent::MatchedImage { done: 5, total: 40 })
        );
        assert_eq!(
            parse_line("Initializing with image pair #6 and #12"),
            Some(LogEvent::Initialized)
        );
        assert_eq!(
            parse_line("Registering image #8 (3)"),
            Some(LogEvent::Registered { registered: 3 })
        );
        for other in [
            "",
            "  Features:        6706",
            "Processed file [x/12]",
            "Matching block [0/1, 1/1]",
            "Registering image #8",
            "Elapsed time: 0.187 [minutes]",
        ] {
            assert_eq!(parse_line(other), None, "{other:?}");
        }
    }
}
