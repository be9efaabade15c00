//! The DDS participant of one process, kept on loopback or on one configured interface, and
//! the typed publishers and subscriptions it opens by ROS 2 topic name and [`Qos`].

use crate::{msg::Message, qos::Qos, topics};
use ros2_client::{Context, MessageInfo, MessageTypeName, Name, Node, NodeName, NodeOptions};
use rustdds::DomainParticipantBuilder;
use serde::{Deserialize, Deserializer};
use std::net::{IpAddr, Ipv4Addr};

/// The ROS 2 namespace the project's nodes appear in.
pub const NODE_NAMESPACE: &str = "/dinobot";

/// Where the participant speaks (the `[ros2]` table of `dinobot.toml`).
#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WireConfig {
    /// The DDS domain (ROS 2's `ROS_DOMAIN_ID`), 0 to 232; default 0.
    #[serde(default)]
    pub domain_id: u16,
    /// `"loopback"` (default: discovery and data stay on 127.0.0.1, for the simulator on this
    /// machine) or the IP address of the one interface facing the robot's network, e.g.
    /// `"192.168.1.20"`: only that interface joins multicast, sends and is advertised.
    #[serde(default)]
    pub network: Network,
}

/// The interface DDS uses: see [`WireConfig::network`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Network {
    #[default]
    Loopback,
    Interface(IpAddr),
}

impl<'de> Deserialize<'de> for Network {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let text = String::deserialize(d)?;
        Network::parse(&text).map_err(serde::de::Error::custom)
    }
}

impl Network {
    pub fn parse(text: &str) -> Result<Self, String> {
        if text == "loopback" {
            return Ok(Network::Loopback);
        }
        match text.parse::<IpAddr>() {
            Ok(ip) if ip.is_loopback() => Ok(Network::Loopback),
            Ok(ip) if ip.is_unspecified() || ip.is_multicast() => Err(format!(
                "`{text}` is not one interface's address: name the address of the interface facing the robot"
            )),
            Ok(ip) => Ok(Network::Interface(ip)),
            Err(_) => Err(format!(
                "`{text}` is neither \"loopback\" nor an IP address (the address of the interface facing the robot, see `ip -brief addr`)"
            )),
        }
    }

    /// The one local address DDS may use.
    pub fn address(self) -> IpAddr {
        match self {
            Network::Loopback => IpAddr::V4(Ipv4Addr::LOCALHOST),
            Network::Interface(ip) => ip,
        }
    }
}

impl std::fmt::Display for Network {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        match self {
            Network::Loopback => f.write_str("loopback"),
            Network::Interface(ip) => write!(f, "interface {ip}"),
        }
    }
}

impl WireConfig {
    /// The highest domain id ROS 2 allows (the RTPS port formula runs out above it).
    pub const MAX_DOMAIN_ID: u16 = 232;

    pub fn check(&self) -> Result<(), String> {
        if self.domain_id > Self::MAX_DOMAIN_ID {
            return Err(format!(
                "domain_id {} is above {}",
                self.domain_id,
                Self::MAX_DOMAIN_ID
            ));
        }
        Ok(())
    }
}

/// What went wrong on the wire; every message names the topic or the participant.
#[derive(Debug, thiserror::Error)]
pub enum WireError {
    #[error("opening the DDS participant (domain {domain}, {network}): {reason}")]
    Participant {
        domain: u16,
        network: Network,
        reason: String,
    },
    #[error("topic `{topic}`: {reason}")]
    Topic { topic: String, reason: String },
}

fn topic_error(topic: &str, what: &str, e: impl std::fmt::Display) -> WireError {
    WireError::Topic {
        topic: topic.to_string(),
        reason: format!("{what}: {e}"),
    }
}

/// One process's ROS 2 node on its own DDS participant.
pub struct Wire {
    node: Node,
    // Keeps the participant (and its event-loop thread) alive as long as the node.
    _context: Context,
    config: WireConfig,
}

impl Wire {
    /// Opens a participant restricted to the configured network and a node `name` in
    /// [`NODE_NAMESPACE`] (no rosout, no parameter services: nothing but our topics).
    pub fn open(config: &WireConfig, name: &str) -> Result<Wire, WireError> {
        let fail = |reason: String| WireError::Participant {
            domain: config.domain_id,
            network: config.network,
            reason,
        };
        config.check().map_err(fail)?;
        let participant = DomainParticipantBuilder::new(config.domain_id)
            .with_only_networks([config.network.address()])
            // Same-host peers: SPDP to 127.0.0.1's well-known ports, so discovery needs no
            // multicast on `lo` (Linux leaves it off). On a robot network the interface's
            // own multicast does it.
            .same_host_loopback(config.network == Network::Loopback)
            .build()
            .map_err(|e| fail(e.to_string()))?;
        let context =
            Context::from_domain_participant(participant).map_err(|e| fail(e.to_string()))?;
        let node_name = NodeName::new(NODE_NAMESPACE, name)
            .map_err(|e| fail(format!("node name `{name}`: {e}")))?;
        let node = context
            .new_node(node_name, NodeOptions::new().enable_rosout(false))
            .map_err(|e| fail(format!("{e:?}")))?;
        tracing::info!(
            "ROS 2 node {NODE_NAMESPACE}/{name} on DDS domain {}, {}",
            config.domain_id,
            config.network
        );
        Ok(Wire {
            node,
            _context: context,
            config: config.clone(),
        })
    }

    pub fn config(&self) -> &WireConfig {
        &self.config
    }

    fn topic<M: Message>(&mut self, topic: &str, qos: &Qos) -> Result<rustdds::Topic, WireError> {
        qos.check().map_err(|e| topic_error(topic, "QoS", e))?;
        let name = Name::parse(topic)
            .map_err(|e| topic_error(topic, "not a ROS 2 topic name", format!("{e:?}")))?;
        if !name.is_absolute() {
            return Err(topic_error(
                topic,
                "not a ROS 2 topic name",
                "it must start with `/`",
            ));
        }
        self.node
            .create_topic(
                &name,
                MessageTypeName::new(M::PACKAGE, M::NAME),
                &qos.profile(),
            )
            .map_err(|e| topic_error(topic, "creating the DDS topic", e))
    }

    /// A publisher of `M` on `topic` (a ROS 2 name, `/camera/color/image_raw`).
    pub fn publisher<M: Message>(
        &mut self,
        topic: &str,
        qos: &Qos,
    ) -> Result<Publisher<M>, WireError> {
        let t = self.topic::<M>(topic, qos)?;
        let inner = self
            .node
            .create_publisher(&t, Some(qos.profile()))
            .map_err(|e| topic_error(topic, "creating the publisher", e))?;
        Ok(Publisher {
            inner,
            topic: topic.to_string(),
        })
    }

    /// A subscription to `M` on `topic`.
    pub fn subscription<M: Message>(
        &mut self,
        topic: &str,
        qos: &Qos,
    ) -> Result<Subscription<M>, WireError> {
        let t = self.topic::<M>(topic, qos)?;
        let inner = self
            .node
            .create_subscription(&t, Some(qos.profile()))
            .map_err(|e| topic_error(topic, "creating the subscription", e))?;
        Ok(Subscription {
            inner,
            topic: topic.to_string(),
        })
    }
}

/// Publishes `M` on one topic.
pub struct Publisher<M: Message> {
    inner: ros2_client::Publisher<M>,
    topic: String,
}

impl<M: Message> Publisher<M> {
    pub fn publish(&self, message: M) -> Result<(), WireError> {
        self.inner
            .publish(message)
            .map_err(|e| topic_error(&self.topic, "publishing", e))
    }

    /// The ROS 2 topic name.
    pub fn topic(&self) -> &str {
        &self.topic
    }

    /// The DDS topic name (`rt/...`).
    pub fn dds_topic(&self) -> String {
        topics::dds_topic_name(&self.topic)
    }
}

/// A sample taken from a subscription, with the writer's source time stamp when it sent one.
#[derive(Clone, Debug)]
pub struct Received<M> {
    pub message: M,
    /// The DDS source time stamp (the writer's real-time clock at publishing), ns since the
    /// Unix epoch.
    pub published_ns: Option<u64>,
}

/// Takes `M` from one topic without blocking.
pub struct Subscription<M: Message> {
    inner: ros2_client::Subscription<M>,
    topic: String,
}

impl<M: Message> Subscription<M> {
    /// The oldest sample not yet taken, if any. A sample that does not decode as `M` is an
    /// error naming the topic (a publisher of another type under the same type name).
    pub fn take(&self) -> Result<Option<Received<M>>, WireError> {
        let taken = self
            .inner
            .take()
            .map_err(|e| topic_error(&self.topic, "reading", format!("{e:?}")))?;
        Ok(taken.map(|(message, info)| Received {
            message,
            published_ns: source_ns(&info),
        }))
    }

    /// Every sample waiting, oldest first.
    pub fn take_all(&self) -> Result<Vec<Received<M>>, WireError> {
        let mut out = Vec::new();
        while let Some(r) = self.take()? {
            out.push(r);
        }
        Ok(out)
    }

    /// The newest sample waiting; older ones are dropped.
    pub fn take_latest(&self) -> Result<Option<Received<M>>, WireError> {
        Ok(self.take_all()?.pop())
    }

    pub fn topic(&self) -> &str {
        &self.topic
    }
}

fn source_ns(info: &MessageInfo) -> Option<u64> {
    info.source_timestamp().map(|t| t.to_nanos().max(0) as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_network_is_loopback_or_one_interface_address() {
        assert_eq!(Network::parse("loopback"), Ok(Network::Loopback));
        assert_eq!(Network::parse("127.0.0.1"), Ok(Network::Loopback));
        assert_eq!(
            Network::parse("192.168.1.20"),
            Ok(Network::Interface("192.168.1.20".parse().unwrap()))
        );
        assert!(Network::parse("eth0").unwrap_err().contains("neither"));
        assert!(Network::parse("0.0.0.0").is_err());
        assert!(Network::parse("239.255.0.1").is_err());
    }

    #[test]
    fn a_wire_table_rejects_unknown_keys_and_big_domains() {
        let c: WireConfig = toml::from_str("domain_id = 7\nnetwork = \"10.0.0.2\"").unwrap();
        assert_eq!(c.network.address(), "10.0.0.2".parse::<IpAddr>().unwrap());
        assert!(toml::from_str::<WireConfig>("domian_id = 7").is_err());
        assert!(
            WireConfig {
                domain_id: 233,
                ..WireConfig::default()
            }
            .check()
            .is_err()
        );
        assert_eq!(WireConfig::default().network, Network::Loopback);
    }
}
