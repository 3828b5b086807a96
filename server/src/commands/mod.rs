//! One module per `tandem` subcommand. Each takes its parsed arguments and
//! an output stream, so that tests and the binary run the same code.

pub mod eval;
pub mod itvt;
pub mod track;
