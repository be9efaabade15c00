//! What the transport benchmark sends: two fixed 640x480 RGB-D test images (alternating, so a
//! stale or half-written frame fails its checksum), the checksum every receiver computes over
//! all pixels, and the socket side's wire format.
//!
//! The wire format is what a careful engineer would pick for a socket: bincode 2 through serde
//! with fixed-width integers, pixel buffers as byte strings (length + raw bytes, not one
//! element at a time), encoded into a reused buffer and decoded borrowing from the receive
//! buffer, so no frame-sized allocation or extra copy happens per frame.

use serde::{Deserialize, Serialize, Serializer};
use shm_types::trace::TRACE_SLOTS;
use shm_types::{FRAME_MAX_HEIGHT, FRAME_MAX_WIDTH, Intrinsics, Pose, RgbdFrame, Trace};

/// Frame width, pixels.
pub const WIDTH: u32 = FRAME_MAX_WIDTH as u32;
/// Frame height, pixels.
pub const HEIGHT: u32 = FRAME_MAX_HEIGHT as u32;
/// Pixel bytes of one frame: RGB8 plus 16-bit depth.
pub const PIXEL_BYTES: usize = (WIDTH * HEIGHT) as usize * 5;
/// Largest encoded wire frame: the pixels plus generous room for the header fields.
pub const WIRE_MAX_BYTES: usize = PIXEL_BYTES + 4096;

/// Intrinsics of the test images (any plausible pinhole will do).
const INTRINSICS: Intrinsics = Intrinsics {
    fx: 600.0,
    fy: 600.0,
    cx: 320.0,
    cy: 240.0,
};

/// The two images senders alternate between, with their checksums.
pub struct TestImages {
    rgb: [Vec<u8>; 2],
    depth: [Vec<u16>; 2],
    checksums: [u64; 2],
}

impl TestImages {
    /// Deterministic images: sender and receiver build the same ones independently.
    pub fn new() -> Self {
        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        let mut next = move || {
            // xorshift64: fast, and enough to make every pixel matter to the checksum.
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let pixels = (WIDTH * HEIGHT) as usize;
        let mut image = || {
            let rgb: Vec<u8> = (0..pixels * 3).map(|_| next() as u8).collect();
            let depth: Vec<u16> = (0..pixels).map(|_| 300 + (next() % 1200) as u16).collect();
            (rgb, depth)
        };
        let (rgb0, depth0) = image();
        let (rgb1, depth1) = image();
        let checksums = [
            checksum(&rgb0, u16_bytes(&depth0)),
            checksum(&rgb1, u16_bytes(&depth1)),
        ];
        Self {
            rgb: [rgb0, rgb1],
            depth: [depth0, depth1],
            checksums,
        }
    }

    fn index(seq: u64) -> usize {
        (seq % 2) as usize
    }

    /// Colour pixels of frame `seq`.
    pub fn rgb(&self, seq: u64) -> &[u8] {
        &self.rgb[Self::index(seq)]
    }

    /// Depth pixels of frame `seq`.
    pub fn depth(&self, seq: u64) -> &[u16] {
        &self.depth[Self::index(seq)]
    }

    /// The checksum a receiver must find for frame `seq`.
    pub fn expected(&self, seq: u64) -> u64 {
        self.checksums[Self::index(seq)]
    }

    /// Writes frame `seq`'s header and pixels into a (loaned) frame.
    pub fn fill(&self, frame: &mut RgbdFrame) {
        let seq = frame.trace.seq;
        frame.width = WIDTH;
        frame.height = HEIGHT;
        frame.intrinsics = INTRINSICS;
        let n = (WIDTH * HEIGHT) as usize;
        frame.rgb[..n * 3].copy_from_slice(self.rgb(seq));
        frame.depth[..n].copy_from_slice(self.depth(seq));
    }
}

impl Default for TestImages {
    fn default() -> Self {
        Self::new()
    }
}

/// An order-sensitive 64-bit checksum of every colour and depth byte: reading all of them is
/// the point (a zero-copy receiver that never touched the pixels would measure nothing).
pub fn checksum(rgb: &[u8], depth: &[u8]) -> u64 {
    // Four independent lanes: one dependent multiply chain would make the checksum, not the
    // transport, the slowest part of reading a frame.
    let mut lanes = [
        0xCBF2_9CE4_8422_2325u64,
        0x8422_2325_CBF2_9CE4,
        0x9E37_79B9_7F4A_7C15,
        0x7F4A_7C15_9E37_79B9,
    ];
    let mix = |acc: u64, v: u64| (acc.rotate_left(5) ^ v).wrapping_mul(0x0100_0000_01B3);
    for part in [rgb, depth] {
        let blocks = part.chunks_exact(32);
        let tail = blocks.remainder();
        for block in blocks {
            for (lane, word) in lanes.iter_mut().zip(block.chunks_exact(8)) {
                *lane = mix(*lane, u64::from_le_bytes(word.try_into().expect("8 bytes")));
            }
        }
        for &b in tail {
            lanes[0] = mix(lanes[0], b as u64);
        }
        // Mark the end of each part, so bytes cannot move between rgb and depth unnoticed.
        lanes[1] = mix(lanes[1], part.len() as u64);
    }
    lanes.iter().fold(0, |acc, &l| mix(acc, l))
}

/// Depth pixels as their in-memory bytes (little-endian on every host this runs on).
pub fn u16_bytes(depth: &[u16]) -> &[u8] {
    // SAFETY: u8 has alignment 1 and every bit pattern is a valid u8; the byte slice covers
    // exactly the memory of `depth` and borrows it for the same lifetime.
    unsafe { std::slice::from_raw_parts(depth.as_ptr().cast::<u8>(), std::mem::size_of_val(depth)) }
}

/// A frame as the socket side owns it: the same fields as [`RgbdFrame`], heap buffers.
pub struct OwnedFrame {
    /// Sequence number and stamps.
    pub trace: Trace,
    /// Colour pixels.
    pub rgb: Vec<u8>,
    /// Depth pixels.
    pub depth: Vec<u16>,
}

impl OwnedFrame {
    /// An empty frame with room for 640x480.
    pub fn new() -> Self {
        let n = (WIDTH * HEIGHT) as usize;
        Self {
            trace: Trace::new(0),
            rgb: vec![0; n * 3],
            depth: vec![0; n],
        }
    }

    /// Writes frame `seq`'s pixels, as the zero-copy sender does into its loan (the trace is
    /// the caller's: it holds the stamps).
    pub fn fill(&mut self, images: &TestImages, seq: u64) {
        self.rgb.copy_from_slice(images.rgb(seq));
        self.depth.copy_from_slice(images.depth(seq));
    }

    /// The frame's wire view (borrows the pixels; nothing is copied until encoding).
    pub fn wire(&self) -> WireFrame<'_> {
        WireFrame {
            seq: self.trace.seq,
            stamps_ns: self.trace.stamps_ns,
            width: WIDTH,
            height: HEIGHT,
            intrinsics: [INTRINSICS.fx, INTRINSICS.fy, INTRINSICS.cx, INTRINSICS.cy],
            depth_scale: 0.001,
            world_from_camera: pose_array(&Pose::IDENTITY),
            world_from_ee: pose_array(&Pose::IDENTITY),
            robot_state_seq: 0,
            rgb: &self.rgb,
            depth: u16_bytes(&self.depth),
        }
    }
}

impl Default for OwnedFrame {
    fn default() -> Self {
        Self::new()
    }
}

fn pose_array(p: &Pose) -> [f64; 7] {
    let [x, y, z] = p.translation;
    let [qx, qy, qz, qw] = p.rotation_xyzw;
    [x, y, z, qx, qy, qz, qw]
}

/// Every field of an [`RgbdFrame`], as the socket sends it.
#[derive(Debug, Serialize, Deserialize)]
pub struct WireFrame<'a> {
    /// Trace sequence number.
    pub seq: u64,
    /// Trace stamps.
    pub stamps_ns: [u64; TRACE_SLOTS],
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// fx, fy, cx, cy.
    pub intrinsics: [f64; 4],
    /// Metres per depth unit.
    pub depth_scale: f64,
    /// Translation and quaternion.
    pub world_from_camera: [f64; 7],
    /// Translation and quaternion.
    pub world_from_ee: [f64; 7],
    /// Robot state sequence number.
    pub robot_state_seq: u64,
    /// RGB8 bytes.
    #[serde(serialize_with = "as_bytes", borrow)]
    pub rgb: &'a [u8],
    /// Depth as little-endian u16 bytes.
    #[serde(serialize_with = "as_bytes", borrow)]
    pub depth: &'a [u8],
}

/// serde writes `&[u8]` as a sequence of numbers; a byte string is one length and a memcpy.
fn as_bytes<S: Serializer>(bytes: &&[u8], s: S) -> Result<S::Ok, S::Error> {
    s.serialize_bytes(bytes)
}

/// The bincode settings both socket ends use.
pub fn wire_config() -> impl bincode::config::Config {
    bincode::config::standard().with_fixed_int_encoding()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn images_alternate_and_checksums_see_every_byte() {
        let images = TestImages::new();
        assert_ne!(images.expected(1), images.expected(2));
        assert_eq!(images.expected(1), images.expected(3));
        let mut rgb = images.rgb(1).to_vec();
        let depth = u16_bytes(images.depth(1)).to_vec();
        assert_eq!(checksum(&rgb, &depth), images.expected(1));
        let last = rgb.len() - 1;
        rgb[last] ^= 1;
        assert_ne!(checksum(&rgb, &depth), images.expected(1));
    }

    #[test]
    fn wire_frame_round_trips_borrowing_the_pixels() {
        let images = TestImages::new();
        let mut frame = OwnedFrame::new();
        frame.trace = Trace::new(7);
        frame.fill(&images, 7);
        frame.trace.stamps_ns[1] = 42;
        let mut buf = vec![0u8; WIRE_MAX_BYTES];
        let n = bincode::serde::encode_into_slice(frame.wire(), &mut buf, wire_config()).unwrap();
        assert!(n > PIXEL_BYTES && n < PIXEL_BYTES + 512, "{n} bytes");
        let (back, used): (WireFrame, usize) =
            bincode::serde::borrow_decode_from_slice(&buf[..n], wire_config()).unwrap();
        assert_eq!(used, n);
        assert_eq!((back.seq, back.stamps_ns[1], back.width), (7, 42, WIDTH));
        assert_eq!(checksum(back.rgb, back.depth), images.expected(7));
        // Borrowed, not copied: the pixels point into the receive buffer.
        let range = buf.as_ptr_range();
        assert!(range.contains(&back.rgb.as_ptr()));
    }
}
