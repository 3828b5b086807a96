//! Which trial controls the live page offers now, by the server's rules
//! (`tandem-server`'s control loop checks them again and refuses with a
//! reason): a system changes only while the robot is held and no trial is
//! open; a trial starts with none open and ends while one is.

/// What the operator may do now, from the newest frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrialControls {
    pub set_system: bool,
    pub start: bool,
    pub end: bool,
}

impl TrialControls {
    /// As the server decides it: a system changes only while held with no
    /// trial open; a trial starts with none open and ends while one is.
    pub fn of(operator: bool, held: bool, trial_open: bool) -> Self {
        TrialControls {
            set_system: operator && held && !trial_open,
            start: operator && !trial_open,
            end: operator && trial_open,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_controls_follow_the_servers_rules() {
        let held_no_trial = TrialControls::of(true, true, false);
        assert_eq!(held_no_trial, TrialControls { set_system: true, start: true, end: false });
        let running = TrialControls::of(true, false, false);
        assert!(!running.set_system && running.start, "a system changes only while held");
        let open = TrialControls::of(true, true, true);
        assert_eq!(open, TrialControls { set_system: false, start: false, end: true });
        assert_eq!(TrialControls::of(false, true, true), TrialControls { set_system: false, start: false, end: false });
    }
}
