//! The IT/VT decision flow (paper Sec. IV-C, Fig. 5, Sec. V-B): which tree
//! is tracked, which mode the robot is in, and the events that drive the
//! controller. Built on [`crate::hit`]; knows nothing of robots.
//!
//! | module | what it is |
//! |---|---|
//! | [`cell`] | goal regions and the IT/VT trees built from them |
//! | [`thresholds`] | every threshold of Sec. V-B, validated, and a patch of some |
//! | [`itvt`] | the IT/VT switching flow of Fig. 5 (`tandem itvt`) |
//! | [`calls`] | the log of every call into the flow, which what-if replay re-runs |

pub mod calls;
pub mod cell;
pub mod itvt;
pub mod thresholds;
