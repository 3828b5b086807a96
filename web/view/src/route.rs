//! The replay page's route to a moment: `#/replay/{file}@{start_s}`, which
//! the Study page's trials and points link to, and which the replay page
//! reads back (the file opens, then the cursor goes to the moment).

use tandem_shared::protocol::tables::TrialLink;

/// The hash that opens `trial`'s replay at its start (to the millisecond).
pub fn replay_hash(trial: &TrialLink) -> String {
    format!("#/replay/{}@{:.3}", trial.file, trial.start_s)
}

/// The file id and the moment (session s) of a replay hash; `None` if the
/// hash is not a replay of a file.
pub fn parse_replay_hash(hash: &str) -> Option<(String, Option<f64>)> {
    let rest = hash.strip_prefix("#/replay/").filter(|r| !r.is_empty())?;
    match rest.rsplit_once('@') {
        Some((file, at)) if !file.is_empty() => {
            Some((file.to_owned(), at.parse().ok().filter(|s: &f64| s.is_finite())))
        }
        _ => Some((rest.to_owned(), None)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_trial_link_reads_back() {
        let link = TrialLink { file: "session-1797598037676-part2".into(), start_s: 123.4567 };
        let hash = replay_hash(&link);
        assert_eq!(hash, "#/replay/session-1797598037676-part2@123.457");
        assert_eq!(parse_replay_hash(&hash), Some(("session-1797598037676-part2".into(), Some(123.457))));
        assert_eq!(parse_replay_hash("#/replay/session-1"), Some(("session-1".into(), None)));
        assert_eq!(parse_replay_hash("#/replay/session-1@soon"), Some(("session-1".into(), None)));
        assert_eq!(parse_replay_hash("#/replay/"), None);
        assert_eq!(parse_replay_hash("#/study"), None);
    }
}
