//! ROS 2 messages of VLM-TDP as Rust types, with CDR byte-identical to rclcpp/rclpy.
//!
//! The types are generated at build time from `msg/*.msg` (the `tdp_msgs` ROS package) and
//! `interfaces/<pkg>/` (the standard messages we use), one module per ROS package:
//! `tdp_msgs::sensor_msgs::msg::Image`, `tdp_msgs::tdp_msgs::msg::VoxelTrajectory`,
//! `tdp_msgs::franka_msgs::action::GraspGoal`.
//!
//! ```
//! use tdp_msgs::{cdr, std_msgs::msg::String as RosString, RosMessage};
//! let payload = cdr::encode(&RosString { data: "hi".into() }).unwrap();
//! assert_eq!(payload, [0, 1, 0, 0, 3, 0, 0, 0, b'h', b'i', 0]);
//! assert_eq!(cdr::decode::<RosString>(&payload).unwrap().data, "hi");
//! assert_eq!(RosString::DDS_NAME, "std_msgs::msg::dds_::String_");
//! ```

#![allow(
    clippy::derivable_impls,
    clippy::doc_lazy_continuation,
    clippy::too_long_first_doc_paragraph
)]

pub mod cdr;

include!(concat!(env!("OUT_DIR"), "/messages.rs"));

/// The one conversion between ROS time and nanoseconds. `sec` may be negative (ROS allows
/// times before the epoch); `nanosec` is always in [0, 1e9).
impl builtin_interfaces::msg::Time {
    pub const NANOS_PER_SEC: i64 = 1_000_000_000;

    /// Nanoseconds since the clock's epoch.
    pub fn to_ns(&self) -> i64 {
        i64::from(self.sec) * Self::NANOS_PER_SEC + i64::from(self.nanosec)
    }

    /// The time `ns` nanoseconds after the clock's epoch (saturating at the i32 seconds).
    pub fn from_ns(ns: i64) -> Self {
        let sec = ns.div_euclid(Self::NANOS_PER_SEC);
        Self {
            sec: sec.clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32,
            nanosec: ns.rem_euclid(Self::NANOS_PER_SEC) as u32,
        }
    }

    /// Zero: what a driver that sends no time stamps.
    pub fn is_zero(&self) -> bool {
        self.sec == 0 && self.nanosec == 0
    }

    /// Seconds since the clock's epoch.
    pub fn to_secs_f64(&self) -> f64 {
        f64::from(self.sec) + f64::from(self.nanosec) * 1e-9
    }
}

/// The same conversions for ROS durations (`time_from_start`, timeouts).
impl builtin_interfaces::msg::Duration {
    /// Nanoseconds.
    pub fn to_ns(&self) -> i64 {
        i64::from(self.sec) * builtin_interfaces::msg::Time::NANOS_PER_SEC + i64::from(self.nanosec)
    }

    /// The duration of `ns` nanoseconds (saturating at the i32 seconds).
    pub fn from_ns(ns: i64) -> Self {
        let t = builtin_interfaces::msg::Time::from_ns(ns);
        Self {
            sec: t.sec,
            nanosec: t.nanosec,
        }
    }

    /// Seconds.
    pub fn to_secs_f64(&self) -> f64 {
        f64::from(self.sec) + f64::from(self.nanosec) * 1e-9
    }

    /// The duration of `s` seconds, to the nearest nanosecond.
    pub fn from_secs_f64(s: f64) -> Self {
        Self::from_ns((s * 1e9).round() as i64)
    }
}

use std::sync::OnceLock;

use ros2msg::{Registry, TypeName};

/// A ROS 2 message type: its names and its full `ros2msg` definition.
pub trait RosMessage:
    serde::Serialize
    + serde::de::DeserializeOwned
    + Clone
    + PartialEq
    + std::fmt::Debug
    + Default
    + Send
    + Sync
    + 'static
{
    /// `sensor_msgs/msg/Image`: the name in bags and on the ROS graph.
    const ROS_NAME: &'static str;
    /// `sensor_msgs::msg::dds_::Image_`: the DDS type name ROS 2 registers.
    const DDS_NAME: &'static str;
    /// The type's definition followed by every dependency, as rosbag2 stores it.
    const DEFINITION: &'static str;

    fn type_name() -> TypeName {
        TypeName::parse(Self::ROS_NAME).expect("generated names are valid")
    }
}

/// All definitions this crate knows, for decoding payloads dynamically.
pub fn registry() -> &'static Registry {
    static REGISTRY: OnceLock<Registry> = OnceLock::new();
    REGISTRY.get_or_init(|| {
        let mut registry = Registry::new();
        for (name, text) in DEFINITIONS {
            let name = TypeName::parse(name).expect("generated names are valid");
            registry
                .insert_text(&name, text)
                .expect("build.rs parsed these already");
        }
        registry
    })
}

#[cfg(test)]
mod time_tests {
    use super::builtin_interfaces::msg::Time;

    #[test]
    fn ros_time_and_nanoseconds_round_trip() {
        for ns in [
            0,
            1,
            999_999_999,
            1_000_000_000,
            1_734_480_000_123_456_789,
            -1,
            -1_500_000_000,
        ] {
            assert_eq!(Time::from_ns(ns).to_ns(), ns, "{ns}");
        }
        assert_eq!(
            Time::from_ns(-1),
            Time {
                sec: -1,
                nanosec: 999_999_999
            }
        );
        assert_eq!(Time { sec: 3, nanosec: 5 }.to_ns(), 3_000_000_005);
        assert!(Time::default().is_zero() && !Time::from_ns(1).is_zero());
    }
}
