//! Benchmarks that print figures (never asserted): the node end to end over DDS ([`node`]).

pub mod decode;
pub mod node;
pub mod report;
pub mod training;
