//! Crash-safe file writing.

use std::fs;
use std::io::Write;
use std::path::Path;

/// Writes `bytes` to `path` atomically: a temporary file in the same folder is written, flushed to
/// disk and renamed over `path`, so a reader (or a crash) never sees a half-written file. Missing
/// parent folders are created.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    if path.file_name().is_none() {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            "path has no file name",
        ));
    }
    let tmp = temporary_path(path, None);
    fs::create_dir_all(dir)?;
    let result = (|| {
        let mut f = fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result
}

/// The temporary name under which `target` is written before the rename: `.NAME.PID.tmp` beside
/// it, or `.NAME.PID.tmp.EXT` for a writer that picks its format by extension (the plot writer's
/// PNG backend). [`remove_stale_temporaries`] recognises both.
pub fn temporary_path(target: &Path, extension: Option<&str>) -> std::path::PathBuf {
    let name = target
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let ext = extension.map(|e| format!(".{e}")).unwrap_or_default();
    target.with_file_name(format!(".{name}.{}.tmp{ext}", std::process::id()))
}

/// Deletes the temporary files [`write_atomic`] leaves in `dir` when its process is killed
/// mid-write, and those of the plot writer ([`temporary_path`]). Only for a folder no other
/// process is writing to.
pub fn remove_stale_temporaries(dir: &Path) -> std::io::Result<usize> {
    let mut removed = 0;
    for entry in fs::read_dir(dir)? {
        let entry = entry?;
        let name = entry.file_name();
        let name = name.to_string_lossy();
        let temporary = name.ends_with(".tmp") || name.ends_with(".tmp.png");
        if name.starts_with('.') && temporary && entry.file_type()?.is_file() {
            fs::remove_file(entry.path())?;
            removed += 1;
        }
    }
    Ok(removed)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replaces_whole_file() {
        let dir = std::env::temp_dir().join(format!("csp-io-{}", std::process::id()));
        fs::create_dir_all(&dir).unwrap();
        let p = dir.join("a.json");
        write_atomic(&p, b"first").unwrap();
        write_atomic(&p, b"second").unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"second");
        let leftovers: Vec<_> = fs::read_dir(&dir)
            .unwrap()
            .filter_map(|e| e.ok())
            .filter(|e| e.file_name().to_string_lossy().ends_with(".tmp"))
            .collect();
        assert!(leftovers.is_empty());
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn stale_temporaries_of_every_writer_are_removed_and_nothing_else() {
        let dir = std::env::temp_dir().join(format!("csp-io-stale-{}", std::process::id()));
        fs::create_dir_all(&dir).unwrap();
        for f in [
            ".metrics.csv.123.tmp",
            ".curve.123.tmp.png",
            "metrics.csv",
            "curve.png",
            ".hidden",
        ] {
            fs::write(dir.join(f), b"x").unwrap();
        }
        // And the names the writers really use.
        fs::write(temporary_path(&dir.join("config.toml"), None), b"x").unwrap();
        fs::write(temporary_path(&dir.join("curve.png"), Some("png")), b"x").unwrap();
        assert_eq!(remove_stale_temporaries(&dir).unwrap(), 4);
        let mut left: Vec<String> = fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        left.sort();
        assert_eq!(left, [".hidden", "curve.png", "metrics.csv"]);
        fs::remove_dir_all(&dir).unwrap();
    }
}
