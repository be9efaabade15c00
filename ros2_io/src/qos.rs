//! QoS profiles as the config names them, and their DDS policies.

use ros2_client::QosProfile;
use ros2_client::qos::{Durability, History, Reliability as RosReliability, WhenFull};
use serde::Deserialize;

/// Whether lost samples are resent.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Reliability {
    /// Lost samples stay lost: for streams where only the newest matters (ROS 2's
    /// sensor-data profile). A best-effort reader matches any writer.
    BestEffort,
    /// Lost samples are resent: commands. A reliable reader matches only reliable writers.
    Reliable,
}

/// One topic's QoS (`{ reliability = "best_effort", depth = 5 }` in the config).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Qos {
    /// `"best_effort"` or `"reliable"`.
    pub reliability: Reliability,
    /// Samples kept per topic (keep-last history), at least 1.
    #[serde(default = "default_depth")]
    pub depth: u32,
    /// Keep the last `depth` samples for readers that join later (`transient_local`
    /// durability, as ROS 2 latched topics); default `false` (volatile).
    #[serde(default)]
    pub latched: bool,
}

fn default_depth() -> u32 {
    5
}

impl Qos {
    /// ROS 2's sensor-data profile: best effort, keep last 5, volatile.
    pub const fn sensor_data() -> Self {
        Qos {
            reliability: Reliability::BestEffort,
            depth: 5,
            latched: false,
        }
    }

    /// ROS 2's default profile for commands: reliable, keep last 10, volatile.
    pub const fn reliable() -> Self {
        Qos {
            reliability: Reliability::Reliable,
            depth: 10,
            latched: false,
        }
    }

    /// Reliable and kept for late joiners (the simulator's set-up commands).
    pub const fn latched() -> Self {
        Qos {
            reliability: Reliability::Reliable,
            depth: 10,
            latched: true,
        }
    }

    /// The depth must be at least 1: checked where a config is read.
    pub fn check(&self) -> Result<(), String> {
        if self.depth == 0 {
            Err("depth must be at least 1".into())
        } else {
            Ok(())
        }
    }

    /// The ROS 2 profile. A reliable publisher whose send window is full fails at once
    /// instead of waiting: whoever publishes (the control loop) never blocks on the wire.
    pub fn profile(&self) -> QosProfile {
        let reliability = match self.reliability {
            Reliability::BestEffort => RosReliability::BestEffort,
            Reliability::Reliable => RosReliability::Reliable {
                when_full: WhenFull::Fail,
            },
        };
        let durability = if self.latched {
            Durability::TransientLocal
        } else {
            Durability::Volatile
        };
        QosProfile::subscription_default()
            .reliability(reliability)
            .durability(durability)
            .history(History::KeepLast {
                depth: self.depth.max(1) as usize,
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_config_table_names_the_profile() {
        let q: Qos = toml::from_str("reliability = \"reliable\"\ndepth = 2").unwrap();
        assert_eq!(
            q,
            Qos {
                reliability: Reliability::Reliable,
                depth: 2,
                latched: false
            }
        );
        let q: Qos = toml::from_str("reliability = \"best_effort\"").unwrap();
        assert_eq!(q, Qos::sensor_data());
        assert!(toml::from_str::<Qos>("reliability = \"sometimes\"").is_err());
        assert!(toml::from_str::<Qos>("reliability = \"reliable\"\ndeph = 2").is_err());
        assert!(
            Qos {
                depth: 0,
                ..Qos::reliable()
            }
            .check()
            .is_err()
        );
    }

    #[test]
    fn the_profiles_become_the_ros_profiles_they_name() {
        let p = Qos::sensor_data().profile();
        assert_eq!(p.reliability, RosReliability::BestEffort);
        assert_eq!(p.history, History::KeepLast { depth: 5 });
        assert_eq!(p.durability, Durability::Volatile);
        let p = Qos::latched().profile();
        assert_eq!(p.durability, Durability::TransientLocal);
        assert_eq!(
            p.reliability,
            RosReliability::Reliable {
                when_full: WhenFull::Fail
            }
        );
    }
}
