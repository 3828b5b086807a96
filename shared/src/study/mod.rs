//! The study: the top layer, what a lab runs with Tandem (paper Sec. V-A):
//! participants, each working with every system of the study for a block of
//! trials, in an order that counterbalances the systems.
//!
//! | module | what it is |
//! |---|---|
//! | [`design`] | the orders: balanced Latin squares (Williams designs), the paper's, a fixed one |
//! | [`plan`] | the plan a study folder holds (`study.toml`): each participant's sequence and blocks, and its checks |
//! | [`paper`] | the paper's own Tables I–III, as printed, to show beside a study's |
//! | [`questionnaire`] | the questionnaires' item bank, their answers and how an answer is scored (Table III) |
//! | [`progress`] | where a study stands: the plan against the trials that ended, its next step, its deviations |

pub mod design;
pub mod paper;
pub mod plan;
pub mod progress;
pub mod questionnaire;
