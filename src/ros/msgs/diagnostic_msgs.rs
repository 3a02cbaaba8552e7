//! diagnostic_msgs: the health report every node publishes on `/diagnostics`.

use serde::{Deserialize, Serialize};

use super::Header;

/// diagnostic_msgs/KeyValue.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct KeyValue {
    pub key: String,
    pub value: String,
}

/// diagnostic_msgs/DiagnosticStatus. `level` is one of the `DiagnosticStatus::OK` ... constants
/// (a `byte` on the wire).
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct DiagnosticStatus {
    pub level: u8,
    pub name: String,
    pub message: String,
    pub hardware_id: String,
    pub values: Vec<KeyValue>,
}

impl DiagnosticStatus {
    pub const OK: u8 = 0;
    pub const WARN: u8 = 1;
    pub const ERROR: u8 = 2;
    pub const STALE: u8 = 3;
}

/// diagnostic_msgs/DiagnosticArray.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct DiagnosticArray {
    pub header: Header,
    pub status: Vec<DiagnosticStatus>,
}

#[cfg(test)]
mod tests {
    use super::super::cdr_test::{back, payload, string_at, u32_at};
    use super::*;

    #[test]
    fn a_status_is_its_level_byte_then_three_strings_and_the_pairs() {
        let array = DiagnosticArray {
            header: Header::default(),
            status: vec![DiagnosticStatus {
                level: DiagnosticStatus::WARN,
                name: "n: t".into(),
                message: "m".into(),
                hardware_id: "h".into(),
                values: vec![KeyValue { key: "k".into(), value: "v".into() }],
            }],
        };
        let bytes = payload(&array);
        // header: stamp (8), empty frame id (4 + 1), then the status count aligned to 4
        assert_eq!(u32_at(&bytes, 16), 1);
        assert_eq!(bytes[20], DiagnosticStatus::WARN);
        // the name's length is aligned to 4 after the level byte
        assert_eq!(string_at(&bytes, 24), "n: t");
        assert_eq!(back::<DiagnosticArray>(&bytes), array);
    }
}
