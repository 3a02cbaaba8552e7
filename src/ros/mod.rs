//! ROS 2 glue: message types, input validation, stamp pairing, parameters and the node.
//!
//! Everything but [`node`] is plain functions over plain data, tested without DDS.

pub mod answer;
pub mod args;
pub mod client;
pub mod detections;
pub mod intake;
pub mod logging;
pub mod markers;
pub mod msgs;
pub mod node;
pub mod parameter_services;
pub mod params;
pub mod reader_mix;
pub mod stats;
pub mod sync;
pub mod tf;
pub mod validate;
