//! Which trial controls the live page offers now, by the server's rules
//! (`tandem-server`'s control loop checks them again and refuses with a
//! reason): a system changes only while the robot is held and no trial is
//! open; a trial starts with none open and ends while one is; a study's
//! next step (`study_next`) starts a trial, so it needs one left in the
//! plan and none open.

/// What the operator may do now, from the newest frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrialControls {
    pub set_system: bool,
    pub start: bool,
    pub end: bool,
    pub study_next: bool,
}

impl TrialControls {
    /// As the server decides it: a system changes only while held with no
    /// trial open; a trial starts with none open and ends while one is;
    /// the study's next step needs a planned trial left (`planned_left`).
    pub fn of(operator: bool, held: bool, trial_open: bool, planned_left: bool) -> Self {
        TrialControls {
            set_system: operator && held && !trial_open,
            start: operator && !trial_open,
            end: operator && trial_open,
            study_next: operator && !trial_open && planned_left,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_controls_follow_the_servers_rules() {
        let held_no_trial = TrialControls::of(true, true, false, true);
        assert_eq!(held_no_trial, TrialControls { set_system: true, start: true, end: false, study_next: true });
        let running = TrialControls::of(true, false, false, true);
        assert!(!running.set_system && running.start, "a system changes only while held");
        assert!(running.study_next, "the server sets the system, and says so if the robot is not held");
        let open = TrialControls::of(true, true, true, true);
        assert_eq!(open, TrialControls { set_system: false, start: false, end: true, study_next: false });
        let none = TrialControls { set_system: false, start: false, end: false, study_next: false };
        assert_eq!(TrialControls::of(false, true, false, true), none, "an observer does nothing");
        assert!(!TrialControls::of(true, true, false, false).study_next, "the plan is done");
    }
}
