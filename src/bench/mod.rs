//! Benchmarks that print figures (never asserted): decoding ([`decode`]) and training
//! ([`training`]) throughput, gathered in one [`report`], and the node end to end over DDS ([`node`]).

pub mod decode;
pub mod node;
pub mod report;
pub mod training;
