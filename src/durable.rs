//! Crash-safe file writes: a reader sees the old file or the new one, never a torn one.

use std::io::Write;
use std::path::Path;

/// Writes `bytes` to `path` through a temporary file in the same folder, fsynced and renamed.
/// On any failure (a full disk, a folder that became unwritable) the temporary file is removed
/// and `path` is left as it was.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let written = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = written {
        // Nothing useful can be done if this fails too: the first error is the one to report.
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    if let Ok(d) = std::fs::File::open(dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

/// Space set aside for a file that must be written even when the disk fills up (`pvi run`'s
/// `summary.json`): [`Reserve::new`] writes a hidden file of the given size next to it;
/// [`Reserve::release`] removes it just before the real write, which then has that room.
#[derive(Debug)]
pub struct Reserve {
    path: std::path::PathBuf,
}

impl Reserve {
    /// Sets `bytes` aside in `.<name of path>.reserve` beside `path`.
    pub fn new(path: &Path, bytes: usize) -> std::io::Result<Self> {
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let reserve = path.with_file_name(format!(".{name}.reserve"));
        let result = (|| {
            let mut f = std::fs::File::create(&reserve)?;
            // Written, not just sized: a sparse file would hold no room.
            f.write_all(&vec![b' '; bytes])?;
            f.sync_all()
        })();
        match result {
            Ok(()) => Ok(Self { path: reserve }),
            Err(e) => {
                let _ = std::fs::remove_file(&reserve);
                Err(e)
            }
        }
    }

    /// Frees the space (removes the file).
    pub fn release(self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_write_replaces_the_file_whole_and_leaves_no_temporary() {
        let dir = std::env::temp_dir().join(format!("pvi-durable-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("summary.json");
        write_atomically(&path, b"first, longer content").unwrap();
        write_atomically(&path, b"second").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"second");
        let names: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, vec![std::ffi::OsString::from("summary.json")]);
        // A folder that does not exist is an error, not a panic, and creates nothing.
        assert!(write_atomically(&dir.join("missing/x.json"), b"x").is_err());
        // A failed rename (the target is a folder) leaves no temporary behind.
        std::fs::create_dir(dir.join("taken")).unwrap();
        assert!(write_atomically(&dir.join("taken"), b"x").is_err());
        std::fs::remove_dir(dir.join("taken")).unwrap();
        let names: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, vec![std::ffi::OsString::from("summary.json")]);
        // A reserve holds its room until released.
        let reserve = Reserve::new(&path, 4096).unwrap();
        let held = dir.join(".summary.json.reserve");
        assert_eq!(std::fs::metadata(&held).unwrap().len(), 4096);
        reserve.release();
        assert!(!held.exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
