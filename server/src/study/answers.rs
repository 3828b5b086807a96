//! A study folder's questionnaire answers: `answers.jsonl`, one
//! `tandem_shared::study::questionnaire::AnswerEntry` per line, appended
//! and never rewritten (the module doc there has the conventions).
//!
//! - **Reading** checks every line; a line that does not parse is an error
//!   that names the file and the line, and nothing is appended after it
//!   until it is mended by hand: the file is evidence, and a program that
//!   guessed past damage could bury an answer.
//! - **Appending** writes a questionnaire's entries in one `write` with
//!   `O_APPEND`, then `fsync`s: a crash leaves all of them or a torn last
//!   line, which the next read names. Appends are serialised by the caller
//!   (`tandem serve` holds one lock for the folder).
//! - **Checking** an entry against the plan is `Plan::item_of` (the
//!   participant, the questionnaire, the block, the item) and the item's
//!   scale; an entry that fails is refused, and nothing is written.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use tandem_shared::study::plan::Plan;
use tandem_shared::study::questionnaire::{AnswerEntry, Answers};

/// The answers' file name in a study folder.
pub const ANSWERS_FILE: &str = "answers.jsonl";

/// The answers file of the study in `dir`.
pub fn answers_path(dir: &Path) -> PathBuf {
    dir.join(ANSWERS_FILE)
}

/// Every entry of `dir`'s answers (none if there is no file yet).
pub fn load_answers(dir: &Path) -> Result<Answers> {
    let path = answers_path(dir);
    let text = match std::fs::read_to_string(&path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Answers::default()),
        Err(e) => return Err(e).with_context(|| format!("cannot read {}", path.display())),
    };
    let mut entries = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let entry: AnswerEntry = serde_json::from_str(line).map_err(|e| {
            anyhow::anyhow!(
                "{}:{}: an answer does not read ({e}); the file is never rewritten: mend the line by hand",
                path.display(),
                i + 1
            )
        })?;
        entries.push(entry);
    }
    if !text.is_empty() && !text.ends_with('\n') {
        bail!(
            "{}:{}: the last line is cut short (a write that did not finish); mend it by hand",
            path.display(),
            text.lines().count()
        );
    }
    Ok(Answers { entries })
}

/// Checks `entry` against the plan: the item it answers, and its scale.
pub fn check_entry(plan: &Plan, entry: &AnswerEntry) -> Result<(), String> {
    let item = plan.item_of(&entry.key)?;
    if !item.takes(entry.value) {
        return Err(format!(
            "{} takes {} to {} in steps of {}, not {}",
            item.id, item.min, item.max, item.step, entry.value
        ));
    }
    if entry.correction.as_ref().is_some_and(|r| r.trim().is_empty() || r.chars().any(char::is_control)) {
        return Err("a correction's reason is one line of text".into());
    }
    Ok(())
}

/// Why answers were not appended; nothing was, either way.
#[derive(Debug, thiserror::Error)]
pub enum AppendError {
    /// An entry the plan does not take ([`check_entry`]'s reason).
    #[error("{0}")]
    Refused(String),
    /// The file does not read (a damaged line), or cannot be written.
    #[error(transparent)]
    File(#[from] anyhow::Error),
}

/// Appends `entries`, each checked against `plan`, after checking that the
/// file reads: all of them or none.
pub fn append_answers(dir: &Path, plan: &Plan, entries: &[AnswerEntry]) -> Result<(), AppendError> {
    for entry in entries {
        check_entry(plan, entry).map_err(AppendError::Refused)?;
    }
    load_answers(dir)?;
    append(dir, entries)?;
    Ok(())
}

fn append(dir: &Path, entries: &[AnswerEntry]) -> Result<()> {
    let mut text = String::new();
    for entry in entries {
        text.push_str(&serde_json::to_string(entry)?);
        text.push('\n');
    }
    let path = answers_path(dir);
    let mut file = std::fs::OpenOptions::new()
        .append(true)
        .create(true)
        .open(&path)
        .with_context(|| format!("cannot open {}", path.display()))?;
    file.write_all(text.as_bytes())
        .and_then(|()| file.sync_all())
        .with_context(|| format!("cannot append to {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use tandem_shared::robot::controller::System;
    use tandem_shared::study::plan::{NewPlan, Order};
    use tandem_shared::study::questionnaire::{AnswerKey, paper_post, paper_presurvey};

    fn plan() -> Plan {
        Plan::new(&NewPlan {
            study: "q".into(),
            participants: 2,
            systems: vec![System::Cooperation, System::HitItvt],
            trials: 1,
            order: Order::BalancedLatin,
            questionnaires: vec![paper_presurvey(), paper_post()],
        })
        .unwrap()
    }

    fn entry(item: &str, system: Option<System>, value: i32) -> AnswerEntry {
        let questionnaire = if system.is_some() { "post" } else { "presurvey" };
        AnswerEntry {
            key: AnswerKey {
                participant: "P01".into(),
                questionnaire: questionnaire.into(),
                system,
                item: item.into(),
            },
            value,
            by: "participant (link)".into(),
            unix_ms: 1,
            correction: None,
        }
    }

    #[test]
    fn answers_append_and_read_back_and_a_refused_one_writes_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let plan = plan();
        assert_eq!(load_answers(dir.path()).unwrap(), Answers::default());
        let first = [entry("trust", None, 4), entry("willingness", None, 2)];
        append_answers(dir.path(), &plan, &first).unwrap();
        append_answers(dir.path(), &plan, &[entry("safety", Some(System::HitItvt), 5)]).unwrap();
        assert_eq!(load_answers(dir.path()).unwrap().entries.len(), 3);
        let before = std::fs::read(answers_path(dir.path())).unwrap();
        let refusals = [
            (entry("trust", None, 6), "trust takes 1 to 5"),
            (entry("interact-intent", Some(System::Cooperation), 3), "not asked under cooperation"),
            (entry("safety", Some(System::HitIt), 3), "P01 has no block of hit-it"),
            (entry("safety", None, 3), "presurvey has no item \"safety\""),
            (entry("safety", Some(System::Cooperation), 3), ""),
        ];
        for (bad, says) in &refusals[..4] {
            let both = [refusals[4].0.clone(), bad.clone()];
            let error = append_answers(dir.path(), &plan, &both).unwrap_err().to_string();
            assert!(error.contains(says), "{error}");
        }
        assert_eq!(std::fs::read(answers_path(dir.path())).unwrap(), before, "nothing written");
    }

    #[test]
    fn a_damaged_file_is_named_by_its_line_and_never_appended_to() {
        let dir = tempfile::tempdir().unwrap();
        let plan = plan();
        append_answers(dir.path(), &plan, &[entry("trust", None, 4)]).unwrap();
        let path = answers_path(dir.path());
        let mut damaged = std::fs::read_to_string(&path).unwrap();
        damaged.push_str("{\"participant\": \"P01\", \"val\n");
        std::fs::write(&path, &damaged).unwrap();
        let error = load_answers(dir.path()).unwrap_err().to_string();
        assert!(error.contains("answers.jsonl:2: an answer does not read"), "{error}");
        let error = append_answers(dir.path(), &plan, &[entry("willingness", None, 3)]).unwrap_err().to_string();
        assert!(error.contains(":2:"), "{error}");
        assert_eq!(std::fs::read_to_string(&path).unwrap(), damaged, "nothing rewritten or appended");
        let torn = damaged.lines().next().unwrap().to_owned() + "\n{\"participant\"";
        std::fs::write(&path, &torn).unwrap();
        let error = load_answers(dir.path()).unwrap_err().to_string();
        assert!(error.contains(":2:"), "{error}");
    }
}
