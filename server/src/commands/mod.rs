//! One module per `tandem` subcommand. Each takes its parsed arguments and
//! an output stream, so that tests and the binary run the same code.

pub mod eval;
pub mod itvt;
#[cfg(not(target_arch = "wasm32"))]
pub mod power;
#[cfg(not(target_arch = "wasm32"))]
pub mod replay;
#[cfg(not(target_arch = "wasm32"))]
pub mod sessions;
#[cfg(not(target_arch = "wasm32"))]
pub mod simulate;
#[cfg(not(target_arch = "wasm32"))]
pub mod study;
pub mod track;
#[cfg(not(target_arch = "wasm32"))]
pub mod users;
