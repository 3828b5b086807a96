//! The study a session belongs to, corrected after the fact: a sidecar
//! `<id>.study.json` beside `<id>.mcap` (the recording itself is never
//! rewritten). The sidecar keeps every edit, newest last, with who made it
//! and when, so a correction loses nothing: the study in force is the last
//! edit's, else the one recorded in the file (`tandem.index`).
//!
//! An edit is written to a temporary file, synced, and renamed over the
//! sidecar: a reader sees the old history or the new one, never half.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use tandem_shared::protocol::study::Study;

use super::replace_whole;

/// One correction of a session's study.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StudyEdit {
    pub study: Study,
    /// `operator@127.0.0.1:50123`, or `operator@… (REST)`.
    pub changed_by: String,
    pub changed_unix_ms: u64,
}

/// A sidecar: every edit, oldest first.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StudySidecar {
    pub edits: Vec<StudyEdit>,
}

impl StudySidecar {
    /// The study in force: the last edit's.
    pub fn current(&self) -> Option<&Study> {
        self.edits.last().map(|e| &e.study)
    }
}

/// The sidecar of the session file `session` (`x.mcap` → `x.study.json`).
pub fn sidecar_path(session: &Path) -> PathBuf {
    session.with_extension("study.json")
}

/// The sidecar of `session`, if it has one; a sidecar that cannot be read
/// is an error that names it (never taken for "no edits").
pub fn read_sidecar(session: &Path) -> Result<Option<StudySidecar>> {
    let path = sidecar_path(session);
    match std::fs::read(&path) {
        Ok(bytes) => {
            Ok(Some(serde_json::from_slice(&bytes).with_context(|| format!("cannot read {}", path.display()))?))
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(e).with_context(|| format!("cannot read {}", path.display())),
    }
}

/// Appends `edit` to the sidecar of `session`; returns the history.
pub fn append_edit(session: &Path, edit: StudyEdit) -> Result<StudySidecar> {
    let mut sidecar = read_sidecar(session)?.unwrap_or_default();
    sidecar.edits.push(edit);
    replace_whole(&sidecar_path(session), &serde_json::to_vec_pretty(&sidecar)?, false)?;
    Ok(sidecar)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn edit(participant: &str, at: u64) -> StudyEdit {
        StudyEdit {
            study: Study { participant: participant.into(), ..Study::default() },
            changed_by: "test".into(),
            changed_unix_ms: at,
        }
    }

    #[test]
    fn every_edit_is_kept_and_the_last_is_in_force() {
        let dir = tempfile::tempdir().unwrap();
        let session = dir.path().join("session-1.mcap");
        std::fs::write(&session, b"untouched").unwrap();
        assert_eq!(read_sidecar(&session).unwrap(), None);
        append_edit(&session, edit("P01", 1)).unwrap();
        let sidecar = append_edit(&session, edit("P02", 2)).unwrap();
        assert_eq!(sidecar.current().unwrap().participant, "P02");
        let read = read_sidecar(&session).unwrap().unwrap();
        assert_eq!(read, sidecar);
        assert_eq!(read.edits.iter().map(|e| e.changed_unix_ms).collect::<Vec<_>>(), [1, 2]);
        assert_eq!(std::fs::read(&session).unwrap(), b"untouched", "the recording is never rewritten");
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names.len(), 2, "no temporary file left: {names:?}");
    }

    #[test]
    fn a_damaged_sidecar_is_an_error_that_names_it_and_is_not_replaced() {
        let dir = tempfile::tempdir().unwrap();
        let session = dir.path().join("s.mcap");
        std::fs::write(sidecar_path(&session), b"{not json").unwrap();
        let error = format!("{:#}", read_sidecar(&session).unwrap_err());
        assert!(error.contains("s.study.json"), "{error}");
        assert!(append_edit(&session, edit("P01", 1)).is_err(), "an edit never drops a history it cannot read");
        assert_eq!(std::fs::read(sidecar_path(&session)).unwrap(), b"{not json");
    }
}
