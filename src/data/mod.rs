//! Data: reading HO-3D as distributed, the prepared feature file, feature frames, scalers and splits.

pub mod features;
pub mod grasp_transfer;
pub mod ho3d;
pub mod pickle;
pub mod prepared;
pub mod scaler;
pub mod split;
