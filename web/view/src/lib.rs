//! What Tandem's operator UI draws and sends, computed without a DOM: the
//! pure logic of `tandem-web`, in a crate of its own so that it builds
//! without Leptos and its tests run natively in the workspace's test build
//! (compiling Leptos natively for them cost the test command minutes).
//!
//! Nothing here decides anything the server decides: the decisions come in
//! the frames (`tandem_shared::protocol`), and this crate turns them into
//! geometry, text and the commands the operator's input makes.
//!
//! | module | what it is |
//! |---|---|
//! | [`history`] | the last 30 s of frames (trails, ribbons, force) |
//! | [`projection`] | the base frame onto the workcell's two SVG views |
//! | [`timeline`] | the replay timeline's scale and its mode lanes |
//! | [`thresholds`] | a threshold draft as a patch, a range as text |
//! | [`study`] | the study fields as typed, read back as a `Study` |
//! | [`trial`] | which trial controls the server's rules allow now |
//! | [`strip`] | the Study page's strip plots, laid out |
//! | [`route`] | the replay's route to a moment, `#/replay/{file}@{s}` |

pub mod history;
pub mod projection;
pub mod route;
pub mod strip;
pub mod study;
pub mod thresholds;
pub mod timeline;
pub mod trial;
