//! The ROS clock of a node: the system clock, or `/clock` under `use_sim_time` (as
//! rclcpp's node clock). Every stamp a node makes and every age it judges comes from it.

use std::sync::atomic::{AtomicI64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use tdp_msgs::builtin_interfaces::msg::Time;

/// A node's ROS time. Cheap to clone and to read from any thread (the policy engine's).
/// Under `use_sim_time` it reads 0 until the first `/clock` arrives, as ROS's clock does.
#[derive(Debug, Clone, Default)]
pub struct RosClock {
    /// The latest `/clock` [ns]; `None` for the system clock.
    sim_ns: Option<Arc<AtomicI64>>,
}

impl RosClock {
    /// The system clock.
    pub fn system() -> Self {
        Self { sim_ns: None }
    }

    /// A clock that follows `/clock`; [`crate::NodeRuntime::follow_clock`] feeds it.
    pub(crate) fn simulated() -> Self {
        Self {
            sim_ns: Some(Arc::new(AtomicI64::new(0))),
        }
    }

    pub fn is_simulated(&self) -> bool {
        self.sim_ns.is_some()
    }

    /// Now [ns since the epoch, or since the simulation's start].
    pub fn now_ns(&self) -> i64 {
        match &self.sim_ns {
            Some(ns) => ns.load(Ordering::Relaxed),
            None => system_time_ns(),
        }
    }

    /// Now, as a message stamp.
    pub fn now(&self) -> Time {
        Time::from_ns(self.now_ns())
    }

    pub(crate) fn set_sim_ns(&self, ns: i64) {
        if let Some(sim) = &self.sim_ns {
            sim.store(ns, Ordering::Relaxed);
        }
    }
}

/// How often [`crate::NodeRuntime::follow_clock`] copies ros2-client's `/clock` time: the
/// twin publishes it at 1 kHz.
pub(crate) const FOLLOW_PERIOD: Duration = Duration::from_millis(1);

/// The system clock as a ROS stamp carries it [ns since the epoch].
pub fn system_time_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as i64)
        .unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_simulated_clock_reads_what_it_was_fed_and_its_clones_agree() {
        let clock = RosClock::simulated();
        let copy = clock.clone();
        assert_eq!(clock.now_ns(), 0, "no /clock yet");
        clock.set_sim_ns(12_500_000_000);
        assert_eq!(copy.now_ns(), 12_500_000_000);
        assert_eq!(
            copy.now(),
            Time {
                sec: 12,
                nanosec: 500_000_000
            }
        );
        let system = RosClock::system();
        system.set_sim_ns(1); // ignored: the system clock is not fed
        let before = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_nanos() as i64;
        assert!((system.now_ns() - before).abs() < 1_000_000_000);
    }
}
