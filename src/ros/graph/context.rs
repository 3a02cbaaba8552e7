//! The DDS participant of a node, on the domain and discovery range ROS 2's variables give.

use anyhow::{anyhow, Result};
use ros2_client::Context;

/// Whether discovery must stay on this machine, as ROS 2 Jazzy reads it: ROS_AUTOMATIC_DISCOVERY_RANGE
/// LOCALHOST or OFF, or the older ROS_LOCALHOST_ONLY=1. Unset means the whole subnet, as in ROS 2.
pub fn localhost_only_from_env() -> bool {
    let range = std::env::var("ROS_AUTOMATIC_DISCOVERY_RANGE").unwrap_or_default();
    matches!(range.trim().to_ascii_uppercase().as_str(), "LOCALHOST" | "OFF")
        || std::env::var("ROS_LOCALHOST_ONLY").is_ok_and(|v| v.trim() == "1")
}

/// A DDS context on `domain_id`. With `localhost_only`, RustDDS joins multicast, sends multicast
/// and advertises locators on the loopback interface alone, so nothing leaves the machine.
pub fn dds_context(domain_id: u16, localhost_only: bool) -> Result<Context> {
    let mut builder = rustdds::DomainParticipantBuilder::new(domain_id);
    if localhost_only {
        builder = builder.with_only_networks([std::net::Ipv4Addr::LOCALHOST]);
    }
    let participant = builder
        .build()
        .map_err(|e| anyhow!("cannot create the DDS participant on domain {domain_id}: {e:?}"))?;
    Context::from_domain_participant(participant)
        .map_err(|e| anyhow!("cannot create the ROS 2 context on domain {domain_id}: {e:?}"))
}

/// The domain id from ROS_DOMAIN_ID (0 when unset), as every ROS 2 node reads it.
pub fn domain_id_from_env() -> Result<u16> {
    match std::env::var("ROS_DOMAIN_ID") {
        Err(_) => Ok(0),
        Ok(s) if s.trim().is_empty() => Ok(0),
        Ok(s) => match s.trim().parse::<u16>() {
            Ok(d) if d <= 232 => Ok(d),
            _ => Err(anyhow!("ROS_DOMAIN_ID={s:?} is not a domain id from 0 to 232")),
        },
    }
}
