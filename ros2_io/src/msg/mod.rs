//! The standard ROS 2 messages the project speaks, one module per ROS package, field for
//! field in the order of the `.msg` definitions (CDR has no field names: the order is the
//! format).

pub mod builtin_interfaces;
pub mod dinobot_msgs;
pub mod geometry_msgs;
pub mod sensor_msgs;
pub mod std_msgs;
pub mod tf2_msgs;

use serde::{Serialize, de::DeserializeOwned};

/// A message type with its ROS 2 name (`package/msg/Name`).
pub trait Message: Serialize + DeserializeOwned + Send + 'static {
    const PACKAGE: &'static str;
    const NAME: &'static str;

    /// The DDS type name ROS 2 uses for it: `package::msg::dds_::Name_`.
    fn dds_type_name() -> String {
        format!("{}::msg::dds_::{}_", Self::PACKAGE, Self::NAME)
    }
}

/// Declares `impl Message` for types of one package.
macro_rules! ros_message {
    ($package:literal: $($ty:ident),+ $(,)?) => {
        $(impl $crate::msg::Message for $ty {
            const PACKAGE: &'static str = $package;
            const NAME: &'static str = stringify!($ty);
        })+
    };
}
pub(crate) use ros_message;

#[cfg(test)]
pub(crate) mod cdr {
    //! Encoding through the same CDR adapters the wire uses, for the round-trip tests.
    use rustdds::{
        CDRDeserializerAdapter, CDRSerializerAdapter, RepresentationIdentifier,
        no_key::{DeserializerAdapter, SerializerAdapter},
    };

    /// The CDR_LE encapsulation header the wire puts before every sample.
    const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

    /// A sample as it travels: the encapsulation header, then the body.
    pub fn encode<M: super::Message>(message: &M) -> Vec<u8> {
        let body = CDRSerializerAdapter::<M>::to_bytes(message).expect("serialises");
        [&CDR_LE[..], &body[..]].concat()
    }

    pub fn decode<M: super::Message>(bytes: &[u8]) -> M {
        assert_eq!(bytes[..4], CDR_LE, "not CDR little-endian");
        CDRDeserializerAdapter::<M>::from_bytes(&bytes[4..], RepresentationIdentifier::CDR_LE)
            .expect("deserialises")
    }

    /// Encodes, decodes and checks the value came back whole.
    pub fn round_trip<M: super::Message + PartialEq + std::fmt::Debug>(message: &M) -> Vec<u8> {
        let bytes = encode(message);
        assert_eq!(&decode::<M>(&bytes), message);
        bytes
    }
}
