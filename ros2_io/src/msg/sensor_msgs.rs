//! `sensor_msgs`: camera images and their calibration.

use super::std_msgs::Header;
use serde::{Deserialize, Serialize};

/// `sensor_msgs/msg/Image`: `height` rows of `step` bytes each, pixels as `encoding` says
/// (`rgb8`, `bgr8`, `16UC1`, `32FC1`, ...).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Image {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub encoding: String,
    pub is_bigendian: u8,
    pub step: u32,
    #[serde(with = "bytes")]
    pub data: Vec<u8>,
}

/// `sensor_msgs/msg/RegionOfInterest`: the part of the full sensor an image covers.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RegionOfInterest {
    pub x_offset: u32,
    pub y_offset: u32,
    pub height: u32,
    pub width: u32,
    pub do_rectify: bool,
}

/// `sensor_msgs/msg/CameraInfo`: the calibration of the images with the same header.
/// `k` is the row-major 3x3 intrinsic matrix (`fx 0 cx; 0 fy cy; 0 0 1`) of the raw image,
/// `p` the 3x4 projection of the rectified one.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CameraInfo {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub distortion_model: String,
    pub d: Vec<f64>,
    pub k: [f64; 9],
    pub r: [f64; 9],
    pub p: [f64; 12],
    pub binning_x: u32,
    pub binning_y: u32,
    pub roi: RegionOfInterest,
}

super::ros_message!("sensor_msgs": Image, RegionOfInterest, CameraInfo);

impl CameraInfo {
    /// A distortion-free pinhole camera of this size and intrinsics.
    pub fn pinhole(
        header: Header,
        width: u32,
        height: u32,
        fx: f64,
        fy: f64,
        cx: f64,
        cy: f64,
    ) -> Self {
        CameraInfo {
            header,
            height,
            width,
            distortion_model: "plumb_bob".into(),
            d: vec![0.0; 5],
            k: [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
            ..CameraInfo::default()
        }
    }

    /// `(fx, fy, cx, cy)` from `k`.
    pub fn intrinsics(&self) -> (f64, f64, f64, f64) {
        (self.k[0], self.k[4], self.k[2], self.k[5])
    }
}

/// Pixel data as one CDR `sequence<uint8>`: a count and the bytes copied whole, not a
/// serde sequence of a million single bytes.
mod bytes {
    use serde::{Deserializer, Serializer, de};

    pub fn serialize<S: Serializer>(data: &[u8], serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_bytes(data)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(deserializer: D) -> Result<Vec<u8>, D::Error> {
        deserializer.deserialize_byte_buf(BytesVisitor)
    }

    struct BytesVisitor;

    impl<'de> de::Visitor<'de> for BytesVisitor {
        type Value = Vec<u8>;

        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            f.write_str("a byte sequence")
        }

        fn visit_bytes<E: de::Error>(self, v: &[u8]) -> Result<Vec<u8>, E> {
            Ok(v.to_vec())
        }

        fn visit_byte_buf<E: de::Error>(self, v: Vec<u8>) -> Result<Vec<u8>, E> {
            Ok(v)
        }

        fn visit_seq<A: de::SeqAccess<'de>>(self, mut seq: A) -> Result<Vec<u8>, A::Error> {
            let mut out = Vec::with_capacity(seq.size_hint().unwrap_or(0));
            while let Some(b) = seq.next_element()? {
                out.push(b);
            }
            Ok(out)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::{builtin_interfaces::Time, cdr};

    fn header() -> Header {
        Header::new(Time { sec: 7, nanosec: 8 }, "camera_color_optical_frame")
    }

    #[test]
    fn an_image_round_trips_with_its_pixels_as_one_counted_block() {
        let image = Image {
            header: header(),
            height: 2,
            width: 3,
            encoding: "rgb8".into(),
            is_bigendian: 0,
            step: 9,
            data: (0..18).collect(),
        };
        let bytes = cdr::round_trip(&image);
        // The pixel block closes the message: its count, then the bytes.
        let tail = &bytes[bytes.len() - 22..];
        assert_eq!(&tail[..4], 18u32.to_le_bytes());
        assert_eq!(&tail[4..], image.data.as_slice());
    }

    #[test]
    fn camera_info_round_trips_with_its_fixed_matrices_uncounted() {
        let info = CameraInfo::pinhole(header(), 640, 480, 600.0, 601.0, 320.5, 240.5);
        let bytes = cdr::round_trip(&info);
        // k follows d's five zeros directly: fixed arrays carry no count. d's count sits
        // before 4 bytes of padding that align its doubles to 8.
        let k: Vec<u8> = info.k.iter().flat_map(|v| v.to_le_bytes()).collect();
        let at = bytes
            .windows(k.len())
            .position(|w| w == k.as_slice())
            .expect("k in the stream");
        assert_eq!(&bytes[at - 40..at], [0u8; 40]);
        assert_eq!(&bytes[at - 48..at - 44], 5u32.to_le_bytes());
        assert_eq!(info.intrinsics(), (600.0, 601.0, 320.5, 240.5));
    }
}
