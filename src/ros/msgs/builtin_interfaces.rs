//! builtin_interfaces: stamps and durations.

use serde::{Deserialize, Serialize};

/// builtin_interfaces/Time.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default, Serialize, Deserialize,
)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    pub fn new(sec: i32, nanosec: u32) -> Self {
        Self { sec, nanosec }
    }

    /// Nanoseconds since the epoch; exact for every stamp (i32 seconds fit easily in i64 ns).
    pub fn as_nanos(&self) -> i64 {
        self.sec as i64 * 1_000_000_000 + self.nanosec as i64
    }

    pub fn from_nanos(ns: i64) -> Self {
        Self {
            sec: ns.div_euclid(1_000_000_000) as i32,
            nanosec: ns.rem_euclid(1_000_000_000) as u32,
        }
    }

    /// A stamp is well formed when its nanoseconds are below one second.
    pub fn is_normalised(&self) -> bool {
        self.nanosec < 1_000_000_000
    }
}

impl std::fmt::Display for Time {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}.{:09}", self.sec, self.nanosec)
    }
}

/// builtin_interfaces/Duration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Duration {
    pub sec: i32,
    pub nanosec: u32,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stamps_convert_to_and_from_nanoseconds() {
        let t = Time::new(-3, 250_000_000);
        assert_eq!(Time::from_nanos(t.as_nanos()), t);
        assert_eq!(t.as_nanos(), -2_750_000_000);
        assert!(!Time::new(0, 1_000_000_000).is_normalised());
    }
}
