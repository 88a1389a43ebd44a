//! placeholder
pub mod cli;
pub mod io;
pub mod progress;
pub mod reconstruct;
pub mod skeleton;
pub mod synthetic;
pub mod take;
#[cfg(test)]
mod test_support;
pub mod track;
