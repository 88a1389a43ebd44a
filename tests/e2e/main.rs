//! End-to-end tests: the CLI on committed datasets, bitwise regeneration, and bad input.

mod bad_input;
mod datasets;
mod demo;
mod faults;
mod hostile;
mod live;
mod osim;
mod pipeline;
mod props;
mod sections;
mod tour;
mod wand_spec;
