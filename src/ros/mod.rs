//! ROS 2 glue, in parts layered as the crate is (`tests/layers.rs` checks it); a part uses its own
//! files and the parts above it in this list, never one below:
//! 1. [`msgs`]: the message types (CDR), by package;
//! 2. [`params`]: the node's parameters, each declared once (and whether it is live); the
//!    parameters file; the rcl_interfaces parameter services, `set` and /parameter_events;
//! 3. [`graph`]: the node in the ROS graph: `--ros-args`, resolved names, the DDS context, QoS,
//!    what discovery shows of the readers;
//! 4. [`diagnostics`]: why inputs go unanswered, counters and timings, the /diagnostics report,
//!    the log;
//! 5. [`answer`]: from checked inputs to the published answer, its messages and markers;
//! 6. [`input`]: what comes in: validation, pairing, detections, TF, the intake, the queue;
//! 7. [`node`]: the running node in the steps of its life (configure, activate, serve, stop) and
//!    its decode worker;
//! 8. [`client`]: the other side of the node over DDS, for the benchmarks and the tests.
//!
//! Everything but [`node`] and [`client`] is plain functions over plain data, tested without DDS.

pub mod answer;
pub mod client;
pub mod diagnostics;
pub mod graph;
pub mod input;
pub mod msgs;
pub mod node;
pub mod params;
