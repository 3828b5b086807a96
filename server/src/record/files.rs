//! Session files on disk, created so that nothing is ever overwritten:
//! `create_new` (never truncate), a suffix for a name that is taken when
//! Tandem chose the name, a refusal when the user did; repairs written to a
//! temporary file and linked into place, never over their input.

use std::fs::{File, OpenOptions};
use std::io::ErrorKind;
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

/// What to do when the file already exists.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OnCollision {
    /// Tandem chose the name: take `NAME-2.mcap`, `NAME-3.mcap`, ...
    Suffix,
    /// The user named the file: refuse, saying so.
    Refuse,
}

/// Creates `path` (or, with [`OnCollision::Suffix`], the first free name
/// after it) for writing, and reading back (the live view reads the chunks
/// just written); returns the file and the path it has.
pub fn create_new(path: &Path, on_collision: OnCollision) -> Result<(File, PathBuf)> {
    let create = |p: &Path| OpenOptions::new().read(true).write(true).create_new(true).open(p);
    match (create(path), on_collision) {
        (Ok(file), _) => Ok((file, path.to_owned())),
        (Err(e), OnCollision::Suffix) if e.kind() == ErrorKind::AlreadyExists => {
            let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
            let extension = path.extension().map(|e| format!(".{}", e.to_string_lossy())).unwrap_or_default();
            for n in 2..1000 {
                let candidate = path.with_file_name(format!("{stem}-{n}{extension}"));
                match create(&candidate) {
                    Ok(file) => return Ok((file, candidate)),
                    Err(e) if e.kind() == ErrorKind::AlreadyExists => continue,
                    Err(e) => return Err(e).with_context(|| format!("cannot create {}", candidate.display())),
                }
            }
            bail!("cannot create {}: it and 998 suffixed names are taken", path.display())
        }
        (Err(e), OnCollision::Refuse) if e.kind() == ErrorKind::AlreadyExists => {
            bail!("{} already exists; it is not overwritten (choose another --out, or remove it)", path.display())
        }
        (Err(e), _) => Err(e).with_context(|| format!("cannot create {}", path.display())),
    }
}

/// True when `a` and `b` are the same file (device and inode), however
/// they are spelt; false when either does not exist.
pub fn same_file(a: &Path, b: &Path) -> bool {
    match (std::fs::metadata(a), std::fs::metadata(b)) {
        (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
        _ => false,
    }
}

/// Writes `out` through `write` into a temporary file beside it, synced,
/// then links it into place: `out` appears whole or not at all, and an
/// existing `out` is never replaced.
pub fn write_into_place<T>(out: &Path, write: impl FnOnce(File) -> Result<T>) -> Result<T> {
    if out.symlink_metadata().is_ok() {
        bail!("{} already exists; it is not overwritten (choose another --out, or remove it)", out.display());
    }
    let name = out.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let temporary = out.with_file_name(format!(".{name}.{}.partial", std::process::id()));
    let (file, temporary) = create_new(&temporary, OnCollision::Refuse)?;
    let sync = file.try_clone()?;
    let result = write(file).and_then(|value| Ok((value, sync.sync_all()?)));
    let linked = result.is_ok().then(|| std::fs::hard_link(&temporary, out));
    let _ = std::fs::remove_file(&temporary);
    let (value, ()) = result?;
    if let Some(Err(e)) = linked {
        bail!("cannot create {}: {e} (it appeared meanwhile, or the folder is not writable)", out.display());
    }
    Ok(value)
}

/// Replaces `path` with `bytes` (creating it if need be): written to a
/// temporary file beside it, synced, then renamed over it, so that a reader
/// sees the old file or the new, never half of one. With `owner_only` the
/// file is readable by its owner alone (0600).
pub fn replace_whole(path: &Path, bytes: &[u8], owner_only: bool) -> Result<()> {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let temporary = path.with_file_name(format!(".{name}.{}.partial", std::process::id()));
    // A stale one of this process id is a dead process's: its mode must not carry over.
    let _ = std::fs::remove_file(&temporary);
    let written = (|| -> std::io::Result<()> {
        let mut options = OpenOptions::new();
        options.write(true).create_new(true);
        if owner_only {
            std::os::unix::fs::OpenOptionsExt::mode(&mut options, 0o600);
        }
        let mut file = options.open(&temporary)?;
        std::io::Write::write_all(&mut file, bytes)?;
        file.sync_all()?;
        std::fs::rename(&temporary, path)
    })();
    if written.is_err() {
        let _ = std::fs::remove_file(&temporary);
    }
    written.with_context(|| format!("cannot write {}", path.display()))
}

/// A regular file, not followed through a symlink.
pub fn is_plain_file(path: &Path) -> bool {
    path.symlink_metadata().is_ok_and(|m| m.file_type().is_file())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_taken_name_gets_a_suffix_or_a_refusal_never_a_truncation() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("session-1.mcap");
        std::fs::write(&path, b"precious").unwrap();
        let (_, second) = create_new(&path, OnCollision::Suffix).unwrap();
        assert_eq!(second, dir.path().join("session-1-2.mcap"));
        let (_, third) = create_new(&path, OnCollision::Suffix).unwrap();
        assert_eq!(third, dir.path().join("session-1-3.mcap"));
        let refused = create_new(&path, OnCollision::Refuse).unwrap_err().to_string();
        assert!(refused.contains("already exists"), "{refused}");
        assert_eq!(std::fs::read(&path).unwrap(), b"precious");
    }

    #[test]
    fn the_same_file_is_recognised_however_it_is_spelt() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.mcap");
        std::fs::write(&path, b"x").unwrap();
        let spelt = dir.path().join(".").join("a.mcap");
        assert!(same_file(&path, &spelt));
        let link = dir.path().join("b.mcap");
        std::os::unix::fs::symlink(&path, &link).unwrap();
        assert!(same_file(&path, &link));
        assert!(!same_file(&path, &dir.path().join("missing.mcap")));
        assert!(is_plain_file(&path) && !is_plain_file(&link));
    }

    #[test]
    fn a_write_into_place_is_whole_or_absent() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("out.mcap");
        let failed: Result<()> = write_into_place(&out, |_| bail!("the disk failed"));
        assert!(failed.is_err() && !out.exists());
        write_into_place(&out, |mut f| Ok(std::io::Write::write_all(&mut f, b"done")?)).unwrap();
        assert_eq!(std::fs::read(&out).unwrap(), b"done");
        assert!(write_into_place(&out, |_| Ok(())).is_err(), "never over an existing file");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1, "no temporary file left");
    }
}
