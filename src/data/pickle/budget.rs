//! A bound on what decoding may make of a file beyond reading it once.
//!
//! Every opcode consumes at least one byte of the file, so the stack and the memo grow at most
//! linearly with it. Copies do not: a memo entry may be fetched and copied, or walked over, any
//! number of times (a buffer turned into one array after another, a list copied into one set
//! after another, a shared array repeated through a list). Each such copy or walk is charged here,
//! so that a few kilobytes cannot ask for gigabytes or hours ("billion laughs").

/// The budget of one decoding.
#[derive(Debug)]
pub(super) struct Budget {
    values_left: usize,
    bytes_left: usize,
}

/// The budget of one decoding is spent.
#[derive(Debug, thiserror::Error)]
#[error("data expands far beyond the file (shared references repeated too often)")]
pub struct Expands;

impl Budget {
    /// A budget no honest pickle comes near: about one value per input byte, and data bytes copied
    /// 8 times over.
    pub(super) fn for_input(len: usize) -> Budget {
        Budget { values_left: len + 1024, bytes_left: len.saturating_mul(8) + (1 << 20) }
    }

    /// Charges one value of `bytes` bytes.
    pub(super) fn value(&mut self, bytes: usize) -> Result<(), Expands> {
        self.values(1, bytes)
    }

    /// Charges `values` values holding `bytes` bytes in all.
    pub(super) fn values(&mut self, values: usize, bytes: usize) -> Result<(), Expands> {
        if values > self.values_left || bytes > self.bytes_left {
            return Err(Expands);
        }
        self.values_left -= values;
        self.bytes_left -= bytes;
        Ok(())
    }

    /// Charges bytes copied or walked over.
    pub(super) fn bytes(&mut self, bytes: usize) -> Result<(), Expands> {
        self.values(0, bytes)
    }
}
