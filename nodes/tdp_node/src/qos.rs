//! QoS as configured (presets or explicit fields) and as DDS wants it.
//!
//! The profile type itself is [`tdp_rosbag::QosProfile`] — the same one bags record —
//! so a recorded topic can be replayed with exactly the QoS it was offered with.

use std::time::Duration;

use ros2_client::qos as ros;
use serde::{Deserialize, Deserializer};
use tdp_rosbag::{Durability, History, QosDuration, QosProfile, Reliability};

/// A QoS in a config file: `sensor_data`, `reliable`, `latched`, `default`, or a map of
/// explicit fields (`reliability`, `durability`, `history`, `depth`) over `default`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct QosSpec(pub QosProfile);

/// ROS 2's presets, named as in rclcpp.
pub fn preset(name: &str) -> Option<QosProfile> {
    Some(match name {
        // Camera and joint-state streams: newest wins, never block the driver.
        "sensor_data" => QosProfile::sensor_data(),
        // Commands and plans: every message arrives.
        "reliable" | "default" => QosProfile::ros_default(),
        // Plans, static transforms: late joiners get the last message.
        "latched" => latched(),
        _ => return None,
    })
}

/// Reliable + transient-local, depth 1 (what ROS calls a latched topic).
pub fn latched() -> QosProfile {
    QosProfile {
        durability: Durability::TransientLocal,
        depth: 1,
        ..QosProfile::ros_default()
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Explicit {
    #[serde(default)]
    reliability: Option<String>,
    #[serde(default)]
    durability: Option<String>,
    #[serde(default)]
    history: Option<String>,
    #[serde(default)]
    depth: Option<u32>,
}

impl<'de> Deserialize<'de> for QosSpec {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        use serde::de::Error;
        let value = serde_yaml::Value::deserialize(d)?;
        if let Some(name) = value.as_str() {
            return preset(name)
                .map(QosSpec)
                .ok_or_else(|| D::Error::custom(format!("unknown QoS preset '{name}' (expected sensor_data, reliable, latched, default, or a map of fields)")));
        }
        let e: Explicit = serde_yaml::from_value(value).map_err(D::Error::custom)?;
        let mut p = QosProfile::ros_default();
        if let Some(r) = e.reliability {
            p.reliability = match r.as_str() {
                "reliable" => Reliability::Reliable,
                "best_effort" => Reliability::BestEffort,
                other => {
                    return Err(D::Error::custom(format!(
                        "reliability '{other}' (expected reliable or best_effort)"
                    )))
                }
            };
        }
        if let Some(x) = e.durability {
            p.durability = match x.as_str() {
                "volatile" => Durability::Volatile,
                "transient_local" => Durability::TransientLocal,
                other => {
                    return Err(D::Error::custom(format!(
                        "durability '{other}' (expected volatile or transient_local)"
                    )))
                }
            };
        }
        if let Some(h) = e.history {
            p.history = match h.as_str() {
                "keep_last" => History::KeepLast,
                "keep_all" => History::KeepAll,
                other => {
                    return Err(D::Error::custom(format!(
                        "history '{other}' (expected keep_last or keep_all)"
                    )))
                }
            };
        }
        if let Some(depth) = e.depth {
            if depth == 0 {
                return Err(D::Error::custom("depth must be at least 1"));
            }
            p.depth = depth;
        }
        Ok(QosSpec(p))
    }
}

fn duration(d: QosDuration) -> Option<Duration> {
    (!d.is_infinite()).then(|| Duration::new(d.sec, d.nsec as u32))
}

/// The ros2-client form of a profile. Reliable writers wait up to 100 ms for space in a
/// full send window rather than fail at once.
pub fn to_ros2_client(p: &QosProfile) -> ros::QosProfile {
    ros::QosProfile {
        reliability: match p.reliability {
            Reliability::BestEffort => ros::Reliability::BestEffort,
            _ => ros::Reliability::Reliable {
                when_full: ros::WhenFull::Wait(Duration::from_millis(100)),
            },
        },
        durability: match p.durability {
            Durability::TransientLocal => ros::Durability::TransientLocal,
            _ => ros::Durability::Volatile,
        },
        history: match p.history {
            History::KeepAll => ros::History::KeepAll,
            _ => ros::History::KeepLast {
                depth: p.depth.max(1) as usize,
            },
        },
        deadline: duration(p.deadline),
        lifespan: duration(p.lifespan),
        liveliness: ros::Liveliness::Automatic,
        liveliness_lease: duration(p.liveliness_lease_duration),
    }
}

/// ROS 2 actions' QoS as rclcpp sets it: services and feedback reliable, the status
/// topic latched (a late client still sees its goals' states).
pub fn action_server_policies() -> ros2_client::action::ActionServerQosPolicies {
    let (reliable, latched) = (
        to_ros2_client(&QosProfile::ros_default()),
        to_ros2_client(&latched()),
    );
    ros2_client::action::ActionServerQosPolicies {
        goal_service: reliable.clone(),
        result_service: reliable.clone(),
        cancel_service: reliable.clone(),
        feedback_publisher: reliable,
        status_publisher: latched,
    }
}

/// The client side of [`action_server_policies`].
pub fn action_client_policies() -> ros2_client::action::ActionClientQosPolicies {
    let (reliable, latched) = (
        to_ros2_client(&QosProfile::ros_default()),
        to_ros2_client(&latched()),
    );
    ros2_client::action::ActionClientQosPolicies {
        goal_service: reliable.clone(),
        result_service: reliable.clone(),
        cancel_service: reliable.clone(),
        feedback_subscription: reliable,
        status_subscription: latched,
    }
}

/// The profile a remote writer offers, from what discovery tells about it.
pub fn from_dds(qos: &rustdds::QosPolicies) -> QosProfile {
    use rustdds::policy;
    let mut p = QosProfile::ros_default();
    p.reliability = match qos.reliability() {
        Some(policy::Reliability::BestEffort) => Reliability::BestEffort,
        _ => Reliability::Reliable,
    };
    p.durability = match qos.durability() {
        Some(policy::Durability::TransientLocal) => Durability::TransientLocal,
        _ => Durability::Volatile,
    };
    match qos.history() {
        Some(policy::History::KeepAll) => p.history = History::KeepAll,
        Some(policy::History::KeepLast { depth }) => p.depth = depth.max(1) as u32,
        None => {}
    }
    p
}
