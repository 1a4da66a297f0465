//! QoS profiles as rosbag2 stores them in `offered_qos_profiles` (a YAML list).
//!
//! Humble writes the policies as integers (rmw enum values), Jazzy as names; both are
//! read, and we write the Humble form, which every distro reads.

use std::fmt::{self, Write as _};

use serde::Deserialize;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum History {
    SystemDefault,
    KeepLast,
    KeepAll,
    Unknown,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reliability {
    SystemDefault,
    Reliable,
    BestEffort,
    Unknown,
    BestAvailable,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Durability {
    SystemDefault,
    TransientLocal,
    Volatile,
    Unknown,
    BestAvailable,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Liveliness {
    SystemDefault,
    Automatic,
    ManualByTopic,
    Unknown,
    BestAvailable,
}

/// A QoS duration; rmw's "infinite" is sec 9223372036, nsec 854775807.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub struct QosDuration {
    pub sec: u64,
    pub nsec: u64,
}

impl QosDuration {
    pub const INFINITE: Self = Self {
        sec: 9_223_372_036,
        nsec: 854_775_807,
    };

    pub fn is_infinite(&self) -> bool {
        // Old rosbag2 wrote 2147483647 / 4294967295 for "infinite".
        *self == Self::INFINITE
            || (self.sec == 2_147_483_647 && self.nsec == 4_294_967_295)
            || (self.sec == 0 && self.nsec == 0)
    }
}

/// One offered QoS profile of a topic's publisher.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct QosProfile {
    pub history: History,
    pub depth: u32,
    pub reliability: Reliability,
    pub durability: Durability,
    pub deadline: QosDuration,
    pub lifespan: QosDuration,
    pub liveliness: Liveliness,
    pub liveliness_lease_duration: QosDuration,
    pub avoid_ros_namespace_conventions: bool,
}

impl QosProfile {
    /// ROS 2's default for publishers: reliable, volatile, keep last 10.
    pub fn ros_default() -> Self {
        Self {
            history: History::KeepLast,
            depth: 10,
            reliability: Reliability::Reliable,
            durability: Durability::Volatile,
            deadline: QosDuration::INFINITE,
            lifespan: QosDuration::INFINITE,
            liveliness: Liveliness::Automatic,
            liveliness_lease_duration: QosDuration::INFINITE,
            avoid_ros_namespace_conventions: false,
        }
    }

    /// `sensor_data`: best effort, volatile, keep last 5.
    pub fn sensor_data() -> Self {
        Self {
            reliability: Reliability::BestEffort,
            depth: 5,
            ..Self::ros_default()
        }
    }

    /// Parses an `offered_qos_profiles` value (Humble integers or Jazzy names).
    pub fn parse_list(yaml: &str) -> Result<Vec<QosProfile>, String> {
        if yaml.trim().is_empty() {
            return Ok(Vec::new());
        }
        let raw: Vec<RawProfile> =
            serde_yaml::from_str(yaml).map_err(|e| format!("offered_qos_profiles: {e}"))?;
        raw.into_iter().map(RawProfile::validate).collect()
    }

    /// The `offered_qos_profiles` YAML that Humble's rosbag2 writes.
    pub fn to_list_yaml(profiles: &[QosProfile]) -> String {
        if profiles.is_empty() {
            return "[]".into();
        }
        let mut out = String::new();
        let duration = |out: &mut String, key: &str, d: QosDuration| {
            let _ = write!(out, "\n  {key}:\n    sec: {}\n    nsec: {}", d.sec, d.nsec);
        };
        for (i, p) in profiles.iter().enumerate() {
            if i > 0 {
                out.push('\n');
            }
            let _ = write!(
                out,
                "- history: {}\n  depth: {}\n  reliability: {}\n  durability: {}",
                p.history.code(),
                p.depth,
                p.reliability.code(),
                p.durability.code()
            );
            duration(&mut out, "deadline", p.deadline);
            duration(&mut out, "lifespan", p.lifespan);
            let _ = write!(out, "\n  liveliness: {}", p.liveliness.code());
            duration(
                &mut out,
                "liveliness_lease_duration",
                p.liveliness_lease_duration,
            );
            let _ = write!(
                out,
                "\n  avoid_ros_namespace_conventions: {}",
                p.avoid_ros_namespace_conventions
            );
        }
        out
    }
}

impl fmt::Display for QosProfile {
    /// `reliable, volatile, keep_last(10)` — the part people check when topics don't match.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}, {}, ",
            self.reliability.name(),
            self.durability.name()
        )?;
        match self.history {
            History::KeepLast => write!(f, "keep_last({})", self.depth),
            other => write!(f, "{}", other.name()),
        }
    }
}

macro_rules! policy {
    ($ty:ident { $($variant:ident = $code:literal, $name:literal;)* }) => {
        impl $ty {
            /// The rmw enum value Humble writes.
            pub fn code(self) -> u8 {
                match self { $(Self::$variant => $code,)* }
            }
            /// The name Jazzy writes.
            pub fn name(self) -> &'static str {
                match self { $(Self::$variant => $name,)* }
            }
            fn parse(raw: &RawPolicy) -> Result<Self, String> {
                match raw {
                    $(RawPolicy::Code($code) => Ok(Self::$variant),)*
                    $(RawPolicy::Name(n) if n == $name => Ok(Self::$variant),)*
                    other => Err(format!("{} has no value {other:?}", stringify!($ty).to_lowercase())),
                }
            }
        }
    };
}

policy!(History { SystemDefault = 0, "system_default"; KeepLast = 1, "keep_last"; KeepAll = 2, "keep_all"; Unknown = 3, "unknown"; });
policy!(Reliability { SystemDefault = 0, "system_default"; Reliable = 1, "reliable"; BestEffort = 2, "best_effort"; Unknown = 3, "unknown"; BestAvailable = 4, "best_available"; });
policy!(Durability { SystemDefault = 0, "system_default"; TransientLocal = 1, "transient_local"; Volatile = 2, "volatile"; Unknown = 3, "unknown"; BestAvailable = 4, "best_available"; });
policy!(Liveliness { SystemDefault = 0, "system_default"; Automatic = 1, "automatic"; ManualByTopic = 3, "manual_by_topic"; Unknown = 4, "unknown"; BestAvailable = 5, "best_available"; });

#[derive(Debug, Deserialize)]
#[serde(untagged)]
enum RawPolicy {
    Code(u8),
    Name(String),
}

#[derive(Debug, Deserialize)]
struct RawProfile {
    history: RawPolicy,
    #[serde(default)]
    depth: u32,
    reliability: RawPolicy,
    durability: RawPolicy,
    deadline: Option<QosDuration>,
    lifespan: Option<QosDuration>,
    liveliness: Option<RawPolicy>,
    liveliness_lease_duration: Option<QosDuration>,
    #[serde(default)]
    avoid_ros_namespace_conventions: bool,
}

impl RawProfile {
    fn validate(self) -> Result<QosProfile, String> {
        Ok(QosProfile {
            history: History::parse(&self.history)?,
            depth: self.depth,
            reliability: Reliability::parse(&self.reliability)?,
            durability: Durability::parse(&self.durability)?,
            deadline: self.deadline.unwrap_or(QosDuration::INFINITE),
            lifespan: self.lifespan.unwrap_or(QosDuration::INFINITE),
            liveliness: match &self.liveliness {
                Some(l) => Liveliness::parse(l)?,
                None => Liveliness::Automatic,
            },
            liveliness_lease_duration: self
                .liveliness_lease_duration
                .unwrap_or(QosDuration::INFINITE),
            avoid_ros_namespace_conventions: self.avoid_ros_namespace_conventions,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn humble_and_jazzy_forms() {
        // As in a Humble bag (shared/external-bags/humble_sample_topics.mcap).
        let humble = "- history: 1\n  depth: 1000\n  reliability: 1\n  durability: 1\n  deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n    sec: 10\n    nsec: 0\n  liveliness: 1\n  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions: false";
        let p = QosProfile::parse_list(humble).unwrap();
        assert_eq!(p.len(), 1);
        assert_eq!(
            (p[0].reliability, p[0].durability, p[0].depth),
            (Reliability::Reliable, Durability::TransientLocal, 1000)
        );
        assert_eq!(p[0].lifespan, QosDuration { sec: 10, nsec: 0 });
        assert_eq!(
            QosProfile::to_list_yaml(&p),
            humble,
            "we write what Humble writes"
        );
        let jazzy = "- history: keep_last\n  depth: 5\n  reliability: best_effort\n  durability: volatile\n  liveliness: automatic";
        let p = QosProfile::parse_list(jazzy).unwrap();
        assert_eq!(p[0].to_string(), "best_effort, volatile, keep_last(5)");
        assert!(
            QosProfile::parse_list("- history: 9\n  reliability: 1\n  durability: 1")
                .unwrap_err()
                .contains("history")
        );
    }
}
