//! The QoS of the node's entities: its topics (the parameters'), tf2_ros's listener profiles,
//! the services' (rclpy's defaults), and the resource limits of its output writers.

use ros2_client::qos::{Durability, History, Reliability, WhenFull};
use ros2_client::QosProfile;

use crate::ros::params::QosReliability;

/// tf2_ros's listener depth for both TF topics.
const TF_DEPTH: usize = 100;

/// The QoS of every topic of the node: `reliability`, volatile, keep last `depth` (the
/// `qos_reliability` and `qos_depth` parameters; rclpy's default profile with their defaults).
pub fn topic_qos(reliability: QosReliability, depth: usize) -> QosProfile {
    let reliability = match reliability {
        QosReliability::Reliable => Reliability::Reliable { when_full: WhenFull::DEFAULT },
        QosReliability::BestEffort => Reliability::BestEffort,
    };
    QosProfile::publisher_default()
        .reliability(reliability)
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth })
}

/// tf2_ros's listener QoS: `/tf` reliable and volatile, `/tf_static` reliable and transient-local
/// (late joiners get the static transforms published before they started), both keep last 100.
pub fn tf_qos() -> (QosProfile, QosProfile) {
    let base = QosProfile::publisher_default()
        .reliability(Reliability::Reliable { when_full: WhenFull::DEFAULT })
        .history(History::KeepLast { depth: TF_DEPTH });
    (base.clone().durability(Durability::Volatile), base.durability(Durability::TransientLocal))
}

/// rclpy's default service QoS (`qos_profile_services_default`): reliable, volatile, keep last 10.
/// The node's servers (generate_grasps, the parameter services) use it, and so do the tests' clients.
pub fn service_qos() -> QosProfile {
    QosProfile::publisher_default()
        .reliability(Reliability::Reliable { when_full: WhenFull::DEFAULT })
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: 10 })
}

/// `qos` with writers that keep at most `max_samples` samples (DDS resource limits; see the
/// output_max_samples parameter). RustDDS's reliable writer frees acknowledged samples only in a
/// clean-up every 6 s, and that clean-up counts best-effort readers, which never acknowledge, so a
/// best-effort reader beside a reliable one would make it keep everything up to its default cap
/// of 8192 samples.
pub fn output_policies(qos: &QosProfile, max_samples: usize) -> rustdds::QosPolicies {
    let max = max_samples.min(i32::MAX as usize) as i32;
    let limits = rustdds::QosPolicyBuilder::new()
        .resource_limits(rustdds::policy::ResourceLimits {
            max_samples: max,
            max_instances: 1,
            max_samples_per_instance: max,
        })
        .build();
    rustdds::QosPolicies::from(qos).modify_by(&limits)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_qos_is_rclpys() {
        let p = crate::ros::params::NodeParams::default();
        let q = topic_qos(p.qos_reliability, p.qos_depth);
        assert!(matches!(q.reliability, Reliability::Reliable { .. }));
        assert_eq!(q.durability, Durability::Volatile);
        assert_eq!(q.history, History::KeepLast { depth: 10 });
    }
}
